"""The batch contract between the data pipeline and the driving models.

The DataModule yields, and every model in :mod:`semdrive.models` consumes, a ``dict`` of
tensors. ``B`` is the batch size and ``K`` the history length (``size.history`` in the
config); index ``K - 1`` along the history axis is the current time step ``t``, index 0
the oldest.

=========== =================================== =============================================
key         dtype, shape                        meaning
=========== =================================== =============================================
camera      float32 (B, K, 3, H, W)             front-camera RGB in [0, 1], oldest frame first
here        float32 (B, K, 3, h, w)             HERE-style visual map render, RGB in [0, 1]
tomtom      float32 (B, K, 3, h, w)             TomTom-like render (``hecker2018`` baseline)
camera_     float32 (B, K, C, gh, gw)           cached frozen backbone features per frame
features                                        (``perception`` stage; cached camera models)
flow        float32 (B, K, 2, mh, mw)           cached optical flow from the previous frame
masks       float32 (B, K, 19, mh, mw)          cached confidence masks in [0, 1]
features    float32 (B, K, F)                   encoded semantic map vector n_t per step
target      float32 (B, 3, 2)                   human (steering, speed) at t+1, t+2, t+3 s,
                                                normalised with the training split's stats
command     float32 (B, 2)                      human (steering, speed) at t, normalised the
                                                same way: the command that drives in closed
                                                loop (t+1..t+3 stay the paper's outputs)
=========== =================================== =============================================

``target[:, 0]`` is the t+1 s action the paper evaluates; ``target[:, :, 0]`` is the
steering-wheel angle and ``target[:, :, 1]`` the speed, both as ``(x - mean) / std`` with
the :class:`NormalisationStats` of the training split. The model's drivelet prediction has
the same layout. ``F`` is fixed by the shards' encoding of the semantic map features and is
given to the models through their config. Models read only the keys they need: a
camera-free model never touches ``camera``, a map-free model never touches ``here``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TypedDict

import torch
from torch import Tensor

from semdrive import contracts
from semdrive.contracts import DRIVELET_SIGNALS, DRIVELET_STEPS, NUM_CLASSES

#: Drivelet steps of the targets and their signals (semdrive.contracts).
HORIZON = DRIVELET_STEPS
SIGNALS = DRIVELET_SIGNALS


class DrivingBatch(TypedDict, total=False):
    """Typed view of the batch dict described in the module docstring."""

    camera: Tensor
    here: Tensor
    tomtom: Tensor
    camera_features: Tensor
    flow: Tensor
    masks: Tensor
    features: Tensor
    target: Tensor
    command: Tensor


@dataclass(frozen=True)
class NormalisationStats:
    """Mean and standard deviation that turn normalised targets back into real units.

    The defaults are Drive360's published constants; the training entry point passes the
    statistics of its own training split.
    """

    steering_mean_deg: float = -5.41
    steering_std_deg: float = 73.41
    speed_mean_kmh: float = 13.43
    speed_std_kmh: float = 7.83

    @classmethod
    def from_normalisation(
        cls, normalisation: Mapping[str, Mapping[str, float]]
    ) -> NormalisationStats:
        """From the shards' ``stats.json`` layout (``ShardDataModule.normalisation``):
        ``{"steering_deg": {"mean", "std"}, "speed_kmh": {"mean", "std"}}``."""
        steering, speed = normalisation["steering_deg"], normalisation["speed_kmh"]
        return cls(
            float(steering["mean"]),
            float(steering["std"]),
            float(speed["mean"]),
            float(speed["std"]),
        )

    @property
    def mean(self) -> Tensor:
        """(2,) tensor: steering mean (degrees), speed mean (km/h)."""
        return torch.tensor([self.steering_mean_deg, self.speed_mean_kmh])

    @property
    def std(self) -> Tensor:
        """(2,) tensor: steering std (degrees), speed std (km/h)."""
        return torch.tensor([self.steering_std_deg, self.speed_std_kmh])


def random_batch(
    batch_size: int = 2,
    history: int = 2,
    image_hw: tuple[int, int] = (36, 64),
    map_hw: tuple[int, int] = (48, 48),
    feature_dim: int | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
    cache_feature_shape: tuple[int, int, int] = (960, 2, 4),
    cache_mask_hw: tuple[int, int] = (18, 32),
    num_classes: int = NUM_CLASSES,
) -> DrivingBatch:
    """A batch that follows the contract, filled with random values (tests and benchmarks);
    the cached inputs at the perception stage's default shapes unless given."""

    def uniform(*shape: int) -> Tensor:
        return torch.rand(*shape, generator=generator).to(device)

    b, k = batch_size, history
    if feature_dim is None:
        feature_dim = contracts.feature_dim()
    batch = DrivingBatch(
        camera=uniform(b, k, 3, *image_hw),
        here=uniform(b, k, 3, *map_hw),
        tomtom=uniform(b, k, 3, *map_hw),
        features=torch.randn(b, k, feature_dim, generator=generator).to(device),
        target=torch.randn(b, HORIZON, len(SIGNALS), generator=generator).to(device),
        command=torch.randn(b, len(SIGNALS), generator=generator).to(device),
    )
    batch["camera_features"] = uniform(b, k, *cache_feature_shape)
    batch["flow"] = torch.randn(b, k, 2, *cache_mask_hw, generator=generator).to(device)
    batch["masks"] = uniform(b, k, num_classes, *cache_mask_hw).softmax(dim=2)
    return batch
