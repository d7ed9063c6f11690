"""The scene builder: reads a map's sources, runs the layers in order, packs the stores.

The builder is what layers share while they work: the inputs (net, OSM features, the
projection, the cell grid), the outputs being collected (ground polygons per layer,
solid batches, materials, signal heads, stats) and a few results a layer leaves for a
later one (car edges, road / sidewalk / building footprints, tree sites).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import shapely

from semdrive.sensors.scene.finalise import finalise_solids, tile_ground
from semdrive.sensors.scene.layer import Batch, RngStream, SceneLayer
from semdrive.sensors.scene.roads import RoadSurfaces
from semdrive.sensors.scene.signals import TrafficSignals, YieldSigns
from semdrive.sensors.scene.sources import (
    Edge,
    Net,
    OsmFeatures,
    Projector,
    parse_net,
    read_osm_features,
)
from semdrive.sensors.scene.store import GROUND_LAYERS, Grid, GroundStore, SolidStore, StaticScene
from semdrive.sensors.scene.structures import (
    AreaTrees,
    BarriersAndTreeRows,
    Buildings,
    BuildingYards,
    GreenAreas,
)
from semdrive.sensors.scene.vegetation import TreesAndLamps

# The layers in build order. Later layers use what earlier ones leave (car edges,
# footprints, tree sites), and the order of materials and solid batches is part of the
# scene (painter's order of equal depths), so changing it changes the rendered frames.
SCENE_LAYERS: tuple[SceneLayer, ...] = (
    RoadSurfaces(),
    Buildings(),
    BuildingYards(),
    GreenAreas(),
    TrafficSignals(),
    YieldSigns(),
    BarriersAndTreeRows(),
    TreesAndLamps(),
)

_SUN = np.array([0.35, -0.94])  # horizontal direction towards the sun (south-ish)
_GRID_MARGIN_M = 250.0  # cells beyond the net's boundary, for what is seen past its edge


class SceneBuilder:
    """Builds the ``StaticScene`` of one SUMO net and the OSM file it was converted from."""

    net: Net
    osm: OsmFeatures
    proj: Projector
    grid: Grid

    def __init__(
        self,
        net_path: Path,
        osm_path: Path | None,
        seed: int,
        cell_size_m: float,
        layers: Sequence[SceneLayer] = SCENE_LAYERS,
    ) -> None:
        self.net_path = net_path
        self.osm_path = osm_path
        self.seed = int(seed)
        self.cell_size_m = float(cell_size_m)
        self.layers = tuple(layers)
        self.mats: dict[tuple[tuple[int, ...], int], int] = {}
        self.batches: list[Batch] = []
        self.ground: dict[str, list[shapely.Geometry]] = {k: [] for k in GROUND_LAYERS}
        self.heads: list[tuple[str, int, np.ndarray]] = []  # tl id, link index, centre
        self.stats: dict[str, float] = {}
        # left by one layer for the later ones
        self.car_edges: list[Edge] = []
        self.road_geoms: list[shapely.Geometry] = []
        self.walk_geoms: list[shapely.Geometry] = []
        self.footprints: list[shapely.Geometry] = []
        self.area_trees: tuple[AreaTrees, ...] = ()
        self.tree_row_points = np.zeros((0, 2))

    # materials and randomness ---------------------------------------------------
    def mat(self, rgb: Sequence[float], label: int) -> int:
        """The id of a material (colour rounded to integers, train id), made on first use."""
        key = (tuple(round(c) for c in rgb), int(label))
        if key not in self.mats:
            self.mats[key] = len(self.mats)
        return self.mats[key]

    def shaded_mats(self, rgb: Sequence[float], label: int, normals: np.ndarray) -> np.ndarray:
        """Materials for faces of one colour lit by the sun (8 quantised shade levels)."""
        lam = np.clip(normals[:, :2] @ _SUN, 0.0, 1.0)
        level = np.round(lam * 7).astype(int)
        ids = np.array([self.mat(np.asarray(rgb) * (0.7 + 0.3 * k / 7), label) for k in range(8)])
        return ids[level]

    def rng(self, stream: RngStream) -> np.random.Generator:
        """A fresh generator of one stream: the same seed gives the same scene."""
        return np.random.default_rng([self.seed, int(stream)])

    # build ----------------------------------------------------------------------
    def build(self) -> StaticScene:
        """Read the sources, run every layer, then tile the ground and pack the solids."""
        t0 = time.perf_counter()
        self._read_sources(t0)
        t1 = time.perf_counter()
        for layer in self.layers:
            layer.build(self)
        self.stats["geometry_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        ground = tile_ground(self.ground, self.grid)
        self.stats["tile_ground_s"] = time.perf_counter() - t1
        solids, max_r = finalise_solids(self.batches, self.grid)
        mat_rgb, mat_label = self._material_table()
        self.stats["build_s"] = time.perf_counter() - t0
        self._count(ground, solids)
        return StaticScene(
            origin=self.grid.origin,
            cell_size_m=self.cell_size_m,
            grid_shape=(self.grid.nx, self.grid.ny),
            ground=ground,
            solids=solids,
            mat_rgb=mat_rgb,
            mat_label=mat_label,
            head_tl=tuple(h[0] for h in self.heads),
            head_link=np.array([h[1] for h in self.heads], np.int32),
            head_xyz=np.array([h[2] for h in self.heads], np.float64).reshape(-1, 3),
            max_group_radius_m=max_r,
            seed=self.seed,
            stats=self.stats,
        )

    def _read_sources(self, t0: float) -> None:
        """Parse the net, lay the cell grid over its boundary and read the OSM features."""
        self.net = parse_net(self.net_path)
        self.stats["parse_net_s"] = time.perf_counter() - t0
        self.proj = Projector(self.net.location)
        self.grid = self._grid()
        t1 = time.perf_counter()
        self.osm = read_osm_features(self.osm_path) if self.osm_path is not None else OsmFeatures()
        self.stats["read_osm_s"] = time.perf_counter() - t1

    def _grid(self) -> Grid:
        """Cells over the net's boundary (or its lanes' extent) plus a margin."""
        bnd = [float(v) for v in self.net.location.get("convBoundary", "0,0,0,0").split(",")]
        if bnd[2] <= bnd[0] or bnd[3] <= bnd[1]:
            lanes = [ln.shape for ln in self.net.lanes.values()]
            allpts = np.concatenate(lanes or [np.zeros((1, 2))])
            bnd = [*allpts.min(0).tolist(), *allpts.max(0).tolist()]
        margin = _GRID_MARGIN_M
        cell = self.cell_size_m
        return Grid(
            origin=np.array([bnd[0] - margin, bnd[1] - margin]),
            cell_size_m=cell,
            nx=max(1, math.ceil((bnd[2] - bnd[0] + 2 * margin) / cell)),
            ny=max(1, math.ceil((bnd[3] - bnd[1] + 2 * margin) / cell)),
        )

    def _material_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Colour and train id of every material, indexed by material id."""
        mat_rgb = np.zeros((len(self.mats), 3), np.float32)
        mat_label = np.zeros(len(self.mats), np.uint8)
        for (rgb, label), i in self.mats.items():
            mat_rgb[i] = rgb
            mat_label[i] = label
        return mat_rgb, mat_label

    def _count(self, ground: GroundStore, solids: SolidStore) -> None:
        """Sizes of the built scene, for the stats (and the camera benchmark)."""
        self.stats["ground_rings"] = float(len(ground.ring_layer))
        self.stats["ground_vertices"] = float(len(ground.xy))
        self.stats["solid_groups"] = float(len(solids.group_a))
        self.stats["solid_polygons"] = float(len(solids.poly_mat))
        self.stats["signal_heads"] = float(len(self.heads))
