"""What a built scene is: the cell grid, the ground and solid stores, ``StaticScene``.

Plain numpy arrays and strings only, so a scene pickles and workers can share a cached
copy; the building code lives in the builder and layer modules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# Draw order of the ground: later layers paint over earlier ones.
GROUND_LAYERS: tuple[str, ...] = ("paved", "green", "sidewalk", "road", "marking")


@dataclass(frozen=True, eq=False)
class Grid:
    """The square cells both stores are bucketed into (``origin`` = lower-left corner)."""

    origin: np.ndarray  # (2,)
    cell_size_m: float
    nx: int
    ny: int

    @property
    def n_cells(self) -> int:
        return self.nx * self.ny


@dataclass
class GroundStore:
    """Flat rings (z = 0) per cell; a ring's layer picks its colour and draw order."""

    xy: np.ndarray  # (V, 2) float64 vertices, rings not closed
    ring_start: np.ndarray  # (R + 1,) int64 offsets into xy
    ring_layer: np.ndarray  # (R,) int16 index into GROUND_LAYERS
    cell_rstart: np.ndarray  # (n_cells + 1,) int64 offsets into the rings
    layer_rgb: np.ndarray  # (n_layers, 3) float32
    layer_label: np.ndarray  # (n_layers,) uint8
    layer_lod_f: np.ndarray  # (n_layers,) float32, drawn while cell distance <= lod_f * fx


@dataclass
class SolidStore:
    """Vertical geometry as groups of convex polygons, groups sorted by cell."""

    xyz: np.ndarray  # (V, 3) float64
    u: np.ndarray  # (V,) float32 billboard offset (0 = fixed vertex)
    poly_start: np.ndarray  # (P + 1,) int64 offsets into xyz
    poly_mat: np.ndarray  # (P,) int32 material
    poly_normal: np.ndarray  # (P, 3) float32 face normal; zero = two-sided
    poly_point: np.ndarray  # (P, 3) float64 a point on the face (back-face test)
    poly_lod_f: np.ndarray  # (P,) float32 drawn while depth <= lod_f * fx
    poly_lamp: np.ndarray  # (P,) int32 head * 4 + lamp colour, -1 for no lamp
    group_pstart: np.ndarray  # (G + 1,) int64 offsets into the polygons
    group_a: np.ndarray  # (G, 2) float64 anchor / segment start
    group_b: np.ndarray  # (G, 2) float64 segment end (== a for point objects)
    group_radius: np.ndarray  # (G,) float32 horizontal extent around the centre
    cell_gstart: np.ndarray  # (n_cells + 1,) int64 offsets into the groups


@dataclass
class StaticScene:
    """The static world of one map: ground rings, solids, materials, signal heads."""

    origin: np.ndarray  # (2,) lower-left corner of the cell grid
    cell_size_m: float
    grid_shape: tuple[int, int]  # (nx, ny)
    ground: GroundStore
    solids: SolidStore
    mat_rgb: np.ndarray  # (M, 3) float32
    mat_label: np.ndarray  # (M,) uint8
    head_tl: tuple[str, ...]  # per signal head: SUMO traffic-light id
    head_link: np.ndarray  # (n_heads,) int32 link index into the TLS state string
    head_xyz: np.ndarray  # (n_heads, 3) float64 centre of the housing
    max_group_radius_m: float
    seed: int
    stats: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_files(
        cls,
        net_path: str | Path,
        osm_path: str | Path | None,
        *,
        seed: int,
        cell_size_m: float = 32.0,
    ) -> StaticScene:
        """Build the scene of a SUMO net and the OSM file it was converted from."""
        from semdrive.sensors.scene.builder import SceneBuilder  # the builder needs this module

        return SceneBuilder(
            Path(net_path), None if osm_path is None else Path(osm_path), seed, cell_size_m
        ).build()

    @property
    def n_cells(self) -> int:
        return self.grid_shape[0] * self.grid_shape[1]

    def signal_head_keys(self) -> list[tuple[str, int]]:
        """``(tl_id, link_index)`` of every traffic-light head, in head order."""
        return list(zip(self.head_tl, self.head_link.tolist(), strict=True))
