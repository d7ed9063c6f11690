"""The driving model: optional perception submodules, always the control heads.

Each present submodule turns its input into a latent of the current step t; the latents are
concatenated (the paper's late fusion) and the two control heads predict the drivelet. The
model also owns its imitation loss and the conversion to real units, so that the training
wrappers and the evaluator stay thin (the agent pattern of NAVSIM).

Which inputs each part reads (batch contract in :mod:`semdrive.models.batch`):

=============== ============================== ===========================================
part            reads                          gives the control heads
=============== ============================== ===========================================
camera          ``camera`` (all K), ``features`` ``[z_I,t, h_t]`` (or ``h_t``)
                (all K, with attention only)
visual_map      ``render_key`` at step t       ``z_M,t``
semantic_map    ``features`` at step t         ``z_n,t``
=============== ============================== ===========================================
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semdrive.models.batch import DrivingBatch, NormalisationStats
from semdrive.models.camera import FrontCamera
from semdrive.models.control import ControlHeads
from semdrive.models.semantic_map import SemanticMapEncoder
from semdrive.models.visual_map import VisualMapEncoder


@dataclass
class DrivingPrediction:
    """The model's output for one batch."""

    #: (B, 3, 2) predicted (steering, speed) at t+1, t+2, t+3 s, in normalised units.
    drivelet: Tensor
    #: The same in real units: steering-wheel angle in degrees, speed in km/h.
    drivelet_real: Tensor
    #: (B, K, 19) map-attention promotion weights per history step, or ``None``.
    attention: Tensor | None = None
    #: (B, 2) predicted (steering, speed) now, at t, normalised: the command that drives.
    command: Tensor | None = None
    #: The same in real units.
    command_real: Tensor | None = None

    @property
    def steering_deg(self) -> Tensor:
        """(B,) steering-wheel angle at t+1 s in degrees (positive = left)."""
        return self.drivelet_real[:, 0, 0]

    @property
    def speed_kmh(self) -> Tensor:
        """(B,) speed at t+1 s in km/h."""
        return self.drivelet_real[:, 0, 1]


class DrivingModel(nn.Module):
    """Camera, visual map and semantic map submodules (each optional) + control heads.

    Args:
        feature_dim: width ``F`` of the semantic map vector in the batch; checked on input.
        stats: the training split's target statistics, for real units; stored in the state
            dict so that a checkpoint converts its own predictions.
        camera: front-camera module (with or without segmentation masks and attention).
        visual_map: encoder of the route-map render.
        semantic_map: encoder of ``n_t``.
        control: builds the control heads for the summed latent width.
        render_key: which render the visual map reads, ``"here"`` or ``"tomtom"``.
        drivelet_loss_weight: weight of the drivelet term relative to the t+1 s term.
        command_loss_weight: weight of the term of the command at t (closed loop's input).
        smooth_l1_beta: SmoothL1's switch point from quadratic to linear, normalised units.
    """

    def __init__(
        self,
        feature_dim: int,
        stats: NormalisationStats | Mapping[str, float] | None = None,
        camera: FrontCamera | None = None,
        visual_map: VisualMapEncoder | None = None,
        semantic_map: SemanticMapEncoder | None = None,
        control: Callable[[int], ControlHeads] = ControlHeads,
        render_key: str = "here",
        drivelet_loss_weight: float = 1.0,
        command_loss_weight: float = 1.0,
        smooth_l1_beta: float = 1.0,
    ) -> None:
        super().__init__()
        parts = [p for p in (camera, visual_map, semantic_map) if p is not None]
        if not parts:
            raise ValueError("a driving model needs a camera, a visual map or a semantic map")
        if render_key not in ("here", "tomtom"):
            raise ValueError(f"render_key must be 'here' or 'tomtom', not {render_key!r}")
        self.feature_dim = feature_dim
        self.camera = camera
        self.visual_map = visual_map
        self.semantic_map = semantic_map
        self.control = control(sum(p.out_dim for p in parts))
        self.render_key = render_key
        self.drivelet_loss_weight = drivelet_loss_weight
        self.command_loss_weight = command_loss_weight
        self.smooth_l1_beta = smooth_l1_beta
        if stats is None:
            stats = NormalisationStats()
        elif isinstance(stats, Mapping):
            stats = NormalisationStats(**stats)
        self.register_buffer("target_mean", stats.mean)
        self.register_buffer("target_std", stats.std)

    @property
    def uses_features(self) -> bool:
        """Whether the model reads the semantic map vector (late fusion or attention)."""
        attends = self.camera is not None and self.camera.attention is not None
        return self.semantic_map is not None or attends

    @property
    def inputs(self) -> tuple[str, ...]:
        """The batch keys this model reads (the DataModule decodes only these)."""
        keys: list[str] = []
        if self.camera is not None:
            keys += self.camera.inputs
        if self.visual_map is not None:
            keys.append(self.render_key)
        if self.uses_features:
            keys.append("features")
        return tuple(keys)

    def forward(self, batch: DrivingBatch) -> DrivingPrediction:
        features = batch["features"] if self.uses_features else None
        if features is not None and features.shape[-1] != self.feature_dim:
            raise ValueError(
                f"batch has {features.shape[-1]} semantic map features, "
                f"the model was built for {self.feature_dim}"
            )
        latents: list[Tensor] = []
        attention = None
        if self.camera is not None:
            camera = self.camera(batch, features)
            latents.append(camera.features)
            attention = camera.attention
        if self.visual_map is not None:
            latents.append(self.visual_map(batch[self.render_key][:, -1]))
        if self.semantic_map is not None:
            latents.append(self.semantic_map(features[:, -1]))
        actions = self.control(torch.cat(latents, dim=1))
        command, drivelet = actions[:, 0], actions[:, 1:]
        return DrivingPrediction(
            drivelet, self.to_real_units(drivelet), attention, command, self.to_real_units(command)
        )

    def to_real_units(self, normalised: Tensor) -> Tensor:
        """(..., 2) normalised (steering, speed) -> (degrees, km/h)."""
        return normalised * self.target_std + self.target_mean

    def compute_loss(self, batch: DrivingBatch, prediction: DrivingPrediction) -> dict[str, Tensor]:
        """Imitation loss: SmoothL1 on (steering, speed) at t+1 s plus, weighted, on the
        whole drivelet (t+1..t+3 s) and on the command at t, in normalised units.

        The t+1 s action is the one the paper trains and evaluates; the drivelet term teaches
        the future actions that the discriminator judges; the command at t is what the car is
        given in closed loop (applying a t+1 s prediction now would turn a second early).
        """
        target = batch["target"]
        beta = self.smooth_l1_beta
        next_action = F.smooth_l1_loss(prediction.drivelet[:, 0], target[:, 0], beta=beta)
        drivelet = F.smooth_l1_loss(prediction.drivelet, target, beta=beta)
        command = F.smooth_l1_loss(prediction.command, batch["command"], beta=beta)
        return {
            "loss": next_action
            + self.drivelet_loss_weight * drivelet
            + self.command_loss_weight * command,
            "next_action_loss": next_action,
            "drivelet_loss": drivelet,
            "command_loss": command,
        }

    def describe(self) -> dict[str, object]:
        """Which parts the model has, for run tags and logs."""
        camera = self.camera
        return {
            "camera": camera is not None,
            "render": self.render_key if self.visual_map is not None else None,
            "semantic_map": self.semantic_map is not None,
            "segmentation_masks": camera is not None and camera.masks is not None,
            "attention": camera is not None and camera.attention is not None,
            "camera_source": camera.source if camera is not None else None,
        }

    @property
    def stats(self) -> NormalisationStats:
        """The target statistics currently in the model (those of a loaded checkpoint)."""
        (steering_mean, speed_mean), (steering_std, speed_std) = (
            self.target_mean.tolist(),
            self.target_std.tolist(),
        )
        return NormalisationStats(steering_mean, steering_std, speed_mean, speed_std)
