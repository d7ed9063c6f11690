"""Where the stages' files live under ``data/<world>/`` (docs/DESIGN.md's data layout).

The code builds the folders it passes between stages here instead of spelling them out. The
folders the configs name (``segmentation``, ``perception``, ``evaluation``, ``ablation``,
checkpoints, reports) are defined once there, as ``${data_dir}/...`` keys users override.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class DataLayout:
    """The folders of one world's data (``root`` = ``data/<world>`` or a test's folder)."""

    root: Path

    def __init__(self, root: str | Path) -> None:
        object.__setattr__(self, "root", Path(root))

    @property
    def recordings(self) -> Path:
        """simulate (or the Drive360 import): one folder per route, the Drive360 layout."""
        return self.root / "recordings"

    @property
    def maps(self) -> Path:
        """simulate: the OSM files the routes were driven on (and probe free-flow speeds)."""
        return self.root / "maps"

    @property
    def world(self) -> Path:
        """simulate: the SUMO nets and scenes of the world."""
        return self.root / "world"

    @property
    def matched(self) -> Path:
        return self.root / "matched"

    @property
    def annotated(self) -> Path:
        return self.root / "annotated"

    @property
    def shards(self) -> Path:
        return self.root / "shards"

    @property
    def samples(self) -> Path:
        return self.root / "samples"
