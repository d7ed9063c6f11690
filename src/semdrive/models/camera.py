"""Front-camera module: a per-frame CNN and an LSTM over the K frames of history.

A single image does not show motion, so the paper encodes each of the last K frames into
``z_I`` and runs an LSTM (64 hidden states) over them. Three input variants share this
module, chosen by what it is given:

- plain (models 1-4, 7): the CNN reads RGB.
- ``masks`` (model 5, "segmask"): the CNN reads RGB + the 19 confidence masks of a frozen
  segmentation network, 22 channels.
- ``masks`` + ``attention`` (models 6, 8): the masks are first weighted per class by the
  map attention ``a_t = f(n_t, h_{t-1})``. Because ``a_t`` depends on the LSTM state of the
  previous step, the CNN then runs step by step inside the LSTM loop; without attention all
  K frames go through the CNN as one batch.

Where the frames come from is ``source``: ``"frames"`` runs the CNN (a ResNet18) on the
pixels and the segmentation network on every frame, as the paper does end to end;
``"cache"`` reads what the ``perception`` stage computed once per frame (the frozen
segmentation backbone's features, optical flow, confidence masks) and trains only a small
encoder on top (:class:`~semdrive.models.backbones.CachedFrameEncoder`), which is what makes
converged training affordable on a CPU.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Literal, NamedTuple

import torch
from torch import Tensor, nn

from semdrive.models.attention import MapAttention
from semdrive.models.backbones import ResNet18Encoder
from semdrive.models.segmentation import CachedMasks, SegmentationMasks

Source = Literal["frames", "cache"]
#: Batch keys each source reads (the masks only in the mask models).
SOURCE_INPUTS: dict[str, tuple[str, ...]] = {
    "frames": ("camera",),
    "cache": ("camera_features", "flow"),
}


class CameraOutput(NamedTuple):
    """What the front-camera module hands to the control heads and the evaluator."""

    #: (B, out_dim): ``[z_I,t, h_t]`` (or ``h_t`` alone), the control heads' camera input.
    features: Tensor
    #: (B, K, num_classes) promotion weights ``a_t`` per step, or ``None`` without attention.
    attention: Tensor | None


class FrontCamera(nn.Module):
    """Per-frame encoder -> ``z_I`` -> LSTM(64) over the history.

    Args:
        encoder: builds the per-frame encoder; it must expose ``out_dim``. Hydra passes a
            partial of :class:`ResNet18Encoder` (``source="frames"``, called with
            ``in_channels``: 3, or 3 + the mask classes) or of ``CachedFrameEncoder``
            (``source="cache"``, called with ``mask_classes``).
        lstm_hidden: LSTM hidden size (64 in the paper).
        masks: segmentation confidence masks: :class:`SegmentationMasks` (computed from the
            frames) or :class:`CachedMasks` (read from the cache), matching ``source``.
        attention: map attention that weighs the masks; needs ``masks``.
        latent_to_control: give the control heads ``[z_I,t, h_t]`` as the paper does, or
            ``h_t`` only, as in the FCN-LSTM of Xu et al. 2017.
        source: ``"frames"`` (pixels, end to end) or ``"cache"`` (the perception cache).
    """

    def __init__(
        self,
        encoder: Callable[..., nn.Module] = ResNet18Encoder,
        lstm_hidden: int = 64,
        masks: SegmentationMasks | CachedMasks | None = None,
        attention: MapAttention | None = None,
        latent_to_control: bool = True,
        source: Source = "frames",
    ) -> None:
        super().__init__()
        if source not in SOURCE_INPUTS:
            raise ValueError(f"source must be one of {sorted(SOURCE_INPUTS)}, not {source!r}")
        if masks is not None and isinstance(masks, CachedMasks) != (source == "cache"):
            wanted = "CachedMasks" if source == "cache" else "SegmentationMasks"
            raise ValueError(f"source={source!r} needs {wanted}")
        if attention is not None:
            if masks is None:
                raise ValueError("map attention weighs segmentation masks: give masks too")
            if attention.num_classes != masks.num_classes:
                raise ValueError(
                    f"attention weighs {attention.num_classes} classes, "
                    f"segmentation gives {masks.num_classes}"
                )
            if attention.hidden_dim != lstm_hidden:
                raise ValueError(
                    f"attention reads h_(t-1) of width {attention.hidden_dim}, "
                    f"the LSTM has {lstm_hidden}"
                )
        self.source = source
        self.masks = masks
        self.attention = attention
        mask_classes = masks.num_classes if masks is not None else 0
        if source == "cache":
            self.encoder = encoder(mask_classes=mask_classes)
        else:
            self.encoder = encoder(in_channels=3 + mask_classes)
        self.lstm = nn.LSTMCell(self.encoder.out_dim, lstm_hidden)
        self.lstm_hidden = lstm_hidden
        self.latent_to_control = latent_to_control
        self.out_dim = lstm_hidden + (self.encoder.out_dim if latent_to_control else 0)

    @property
    def inputs(self) -> tuple[str, ...]:
        """The batch keys this module reads."""
        cached_masks = ("masks",) if self.source == "cache" and self.masks is not None else ()
        return SOURCE_INPUTS[self.source] + cached_masks

    def forward(
        self, batch: Mapping[str, Tensor], map_features: Tensor | None = None
    ) -> CameraOutput:
        """``batch`` holds :attr:`inputs`: ``camera`` (B, K, 3, H, W) RGB in [0, 1], or the
        cached ``camera_features`` (B, K, C, gh, gw), ``flow`` (B, K, 2, h, w) and ``masks``
        (B, K, 19, h, w); ``map_features`` (B, K, F) ``n_t``, needed with attention only."""
        if self.source == "cache":
            frames = [batch["camera_features"], batch["flow"]]
            masks = None if self.masks is None else self.masks(batch["masks"])
        else:
            frames = [batch["camera"]]
            masks = None
            if self.masks is not None:
                masks = self.masks(frames[0].flatten(0, 1)).unflatten(0, frames[0].shape[:2])
        batch_size, history = frames[0].shape[:2]
        if self.attention is None:
            latents = self.encoder(
                *(x.flatten(0, 1) for x in frames),
                masks=None if masks is None else masks.flatten(0, 1),
            ).unflatten(0, (batch_size, history))
            hidden = self._run_lstm(latents)
            return CameraOutput(self._control_input(latents[:, -1], hidden), None)
        if map_features is None:
            raise ValueError("map attention needs the semantic map features n_t")
        return self._attend_step_by_step(frames, masks, map_features)

    def _attend_step_by_step(
        self, frames: list[Tensor], masks: Tensor, map_features: Tensor
    ) -> CameraOutput:
        hidden, cell = self._initial_state(frames[0])
        weights = []
        for step in range(frames[0].shape[1]):
            a_t = self.attention(map_features[:, step], hidden)
            promoted = self.attention.promote(a_t, masks[:, step])
            latent = self.encoder(*(x[:, step] for x in frames), masks=promoted)
            hidden, cell = self.lstm(latent, (hidden, cell))
            weights.append(a_t)
        return CameraOutput(self._control_input(latent, hidden), torch.stack(weights, dim=1))

    def _run_lstm(self, latents: Tensor) -> Tensor:
        hidden, cell = self._initial_state(latents)
        for step in range(latents.shape[1]):
            hidden, cell = self.lstm(latents[:, step], (hidden, cell))
        return hidden

    def _initial_state(self, like: Tensor) -> tuple[Tensor, Tensor]:
        zeros = like.new_zeros(like.shape[0], self.lstm_hidden)
        return zeros, zeros

    def _control_input(self, latent: Tensor, hidden: Tensor) -> Tensor:
        return torch.cat([latent, hidden], dim=1) if self.latent_to_control else hidden
