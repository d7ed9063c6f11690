"""Where every stage's files live: one object for the paths of docs/DESIGN.md's data layout.

A world's files are under ``data/<world>/`` (one folder per stage output), its checkpoints under
``checkpoints/<world>/<experiment>/seed<k>/`` and its report under ``reports/<world>/``. The
configs interpolate the same names from the world's (``data/${world.name}``); the code builds
paths here instead of spelling them out.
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

    @classmethod
    def of_world(cls, world: str) -> DataLayout:
        return cls(Path("data") / world)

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
    def segmentation(self) -> Path:
        return self.root / "segmentation"

    @property
    def perception(self) -> Path:
        return self.root / "perception"

    @property
    def shards(self) -> Path:
        return self.root / "shards"

    @property
    def samples(self) -> Path:
        return self.root / "samples"

    @property
    def evaluation(self) -> Path:
        return self.root / "evaluation"

    @property
    def ablation(self) -> Path:
        return self.root / "ablation"


def checkpoint_dir(world: str, experiment: str, seed: int) -> Path:
    """Where one training run of a world, experiment and seed keeps its checkpoints."""
    return Path("checkpoints") / world / experiment / f"seed{seed}"


def report_dir(world: str) -> Path:
    return Path("reports") / world
