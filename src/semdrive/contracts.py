"""What every stage agrees on, in one place (docs/DESIGN.md): the drivelet, the segmentation
classes, the shards' statistics file and the width of the semantic feature vector.

The YAML configs read the same values through the ``contract`` resolver
(``${contract:num_classes}``, registered by :mod:`semdrive.config`), so no number here is
repeated in config, code or tests.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Seconds ahead of t of the actions a sample's target (the drivelet) holds.
DRIVELET_HORIZONS_S: tuple[int, ...] = (1, 2, 3)
#: Steps of the drivelet.
DRIVELET_STEPS = len(DRIVELET_HORIZONS_S)
#: Signals of each action, in this order: steering-wheel angle (deg) and speed (km/h).
DRIVELET_SIGNALS: tuple[str, ...] = ("steering", "speed")
#: Rows per second of every recording (Drive360 and the embedded world).
RATE_HZ = 10

#: The Cityscapes train-id classes (index = train id), as the Cityscapes scripts spell them.
CITYSCAPES_CLASSES: tuple[str, ...] = (
    "road", "sidewalk", "building", "wall", "fence", "pole", "traffic light", "traffic sign",
    "vegetation", "terrain", "sky", "person", "rider", "car", "truck", "bus", "train",
    "motorcycle", "bicycle",
)  # fmt: skip
NUM_CLASSES = len(CITYSCAPES_CLASSES)
#: Label of pixels in none of the classes (never emitted by the embedded camera).
VOID = 255

#: The shards' statistics file (written by the shards stage, read by the DataModule).
SHARD_STATS_FILE = "stats.json"
#: The checkpoint entry with the model's resolved config and the data contract it was trained
#: on (history K, stride): what loads a checkpoint without its training data.
MODEL_RECORD_KEY = "semdrive_model"
#: The perception cache's description (written by the perception stage, read by the models).
PERCEPTION_FILE = "perception.json"


def feature_dim() -> int:
    """Width of the semantic map vector n_t (semdrive.dataset.encoding)."""
    from semdrive.dataset.encoding import feature_layout

    return len(feature_layout()[0])


@dataclass(frozen=True)
class ShardStats:
    """The shards' ``stats.json``: normalisation, sample spec, feature layout and counts."""

    normalisation: dict[str, Any]
    history: int
    stride: int
    feature_names: tuple[str, ...]
    feature_groups: tuple[int, ...]
    samples: dict[str, int]
    shards: dict[str, list[str]]

    @classmethod
    def read(cls, shards_dir: str | Path) -> ShardStats:
        path = Path(shards_dir) / SHARD_STATS_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: run the shards stage first")
        raw = json.loads(path.read_text())
        return cls(
            normalisation=raw["normalisation"],
            history=int(raw["spec"]["history"]),
            stride=int(raw["spec"].get("stride", 1)),
            feature_names=tuple(raw["features"]["names"]),
            feature_groups=tuple(int(g) for g in raw["features"]["groups"]),
            samples={k: int(v) for k, v in raw["samples"].items()},
            shards={k: list(v) for k, v in raw.get("shards", {}).items()},
        )

    @property
    def feature_dim(self) -> int:
        return len(self.feature_names)


_RESOLVED = {
    "num_classes": lambda: NUM_CLASSES,
    "drivelet_steps": lambda: DRIVELET_STEPS,
    "feature_dim": feature_dim,
}


def shards_feature_dim(shards_dir: str | None) -> int:
    """The ``${shards_feature_dim:<dir>}`` resolver: the width of n_t in the shards at
    ``shards_dir`` (the model is built for the data it reads), else the encoding's."""
    if shards_dir and (Path(shards_dir) / SHARD_STATS_FILE).is_file():
        return ShardStats.read(shards_dir).feature_dim
    return feature_dim()


def perception_spec(key: str, perception_dir: str | None, default: Any = None) -> Any:
    """The ``${perception_spec:<key>,<dir>,<default>}`` resolver: a shape of the perception
    cache at ``perception_dir`` (``feature_channels``, ``feature_grid``, ``mask_size``), else
    ``default`` (no cache yet: the perception stage's defaults)."""
    path = Path(perception_dir) / PERCEPTION_FILE if perception_dir else None
    if path is None or not path.is_file():
        return default
    info = json.loads(path.read_text())
    return info[key] if key in info else info["spec"][key]


def resolve(name: str) -> int:
    """The value of the ``${contract:<name>}`` config resolver."""
    if name not in _RESOLVED:
        raise ValueError(f"no contract {name!r}; known: {', '.join(sorted(_RESOLVED))}")
    return _RESOLVED[name]()
