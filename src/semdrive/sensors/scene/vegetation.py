"""The vegetation and street-lamp layer: mapped and seeded trees, bushes and lamps.

Mapped (OSM) trees, tree rows and lamps stand where they are mapped. The rest is
seeded: trees scattered in forests and parks, bushes in scrub, roadside trees outside
built-up areas and a lamp every 30 m inside them. Seeded objects keep clear of roads,
sidewalks and buildings, so a tree never stands in a lane or a house.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import shapely
from scipy.spatial import cKDTree

from semdrive.sensors import labels as L
from semdrive.sensors.scene.geometry import (
    billboard,
    clean_polyline,
    cumlen,
    ngon,
    pole_billboard,
    right_of,
    sample_along,
    vertical_quads,
)
from semdrive.sensors.scene.layer import Batch, Part, RngStream
from semdrive.sensors.scene.sources import Edge
from semdrive.sensors.scene.structures import AreaTrees

if TYPE_CHECKING:
    from semdrive.sensors.scene.builder import SceneBuilder

_CROWNS = ((58, 108, 44), (48, 92, 38), (74, 118, 50), (44, 84, 36), (66, 100, 40))
_TRUNK_RGB = (88, 70, 52)
_LAMP_POLE_RGB = (112, 112, 118)
_LAMP_HEAD_RGB = (150, 150, 155)


class TreesAndLamps:
    """OSM trees and lamps, trees in parks/forests, seeded roadside trees and lamps."""

    def build(self, scene: SceneBuilder) -> None:
        pts_xy, kinds = _osm_points(scene)
        clear = _Clearance([*scene.road_geoms, *scene.walk_geoms, *scene.footprints])
        built_up = _BuiltUp(scene.footprints, scene.grid.origin)
        osm_trees = np.concatenate([pts_xy[kinds == "tree"], scene.tree_row_points])
        add_trees(scene, osm_trees, scene.rng(RngStream.OSM_TREES))
        for area in scene.area_trees:
            _area_trees(scene, area, clear)
        sites = _roadside_sites(scene.car_edges, scene.rng(RngStream.ROADSIDE_SITES))
        if sites.trees:
            tp = np.array(sites.trees)
            tp = tp[~built_up.contains(tp) & clear.free(tp, 1.5)]
            add_trees(scene, tp, scene.rng(RngStream.ROADSIDE_TREES))
        osm_lamps = pts_xy[kinds == "street_lamp"]
        add_lamps(scene, *_lamp_sites(scene, osm_lamps, sites, built_up))


def _osm_points(scene: SceneBuilder) -> tuple[np.ndarray, np.ndarray]:
    """Projected positions of the OSM point features and their kinds."""
    points = scene.osm.points
    pts_ll = np.array([(p[1], p[2]) for p in points]).reshape(-1, 2)
    pts_xy = scene.proj(pts_ll) if len(pts_ll) else np.zeros((0, 2))
    return pts_xy, np.array([p[0] for p in points])


class _Clearance:
    """Ground kept free of seeded trees: roads, sidewalks and buildings."""

    def __init__(self, blocked: list[shapely.Geometry]) -> None:
        geoms = np.array(blocked, dtype=object)
        self._tree = shapely.STRtree(geoms) if len(geoms) else None

    def free(self, p: np.ndarray, clearance_m: float) -> np.ndarray:
        """Which points are at least ``clearance_m`` away from all blocked ground."""
        if self._tree is None or len(p) == 0:
            return np.ones(len(p), bool)
        hit = self._tree.query(shapely.points(p), predicate="dwithin", distance=clearance_m)
        ok = np.ones(len(p), bool)
        ok[hit[0]] = False
        return ok


class _BuiltUp:
    """Built-up land: 64 m cells within one cell of a building's centroid."""

    _CELL_M = 64.0

    def __init__(self, footprints: list[shapely.Geometry], origin: np.ndarray) -> None:
        self._origin = origin
        self._cells: set[tuple[int, int]] = set()
        if footprints:
            cen = shapely.get_coordinates(shapely.centroid(np.array(footprints, dtype=object)))
            for cx, cy in np.floor((cen - origin) / self._CELL_M).astype(int):
                for dx in (-1, 0, 1):
                    for dy in (-1, 0, 1):
                        self._cells.add((cx + dx, cy + dy))

    def contains(self, p: np.ndarray) -> np.ndarray:
        """Which points lie in built-up land."""
        c = np.floor((p - self._origin) / self._CELL_M).astype(int)
        return np.array([(int(a), int(b)) in self._cells for a, b in c], bool).reshape(len(p))


def _area_trees(scene: SceneBuilder, area: AreaTrees, clear: _Clearance) -> None:
    """Trees (or bushes) scattered uniformly inside an area's polygons, on free ground."""
    rng = scene.rng(area.stream)
    pos = []
    for p in area.polygons:
        n = int(min(p.area * area.per_m2, 20000))
        if n == 0:
            continue
        x0, y0, x1, y1 = p.bounds
        frac = max(p.area / max((x1 - x0) * (y1 - y0), 1e-6), 0.05)
        m = int(n / frac) + 1  # candidates in the bounding box, about n of them inside
        cand = np.column_stack([rng.uniform(x0, x1, m), rng.uniform(y0, y1, m)])
        pos.append(cand[shapely.contains_xy(p, cand[:, 0], cand[:, 1])])
    if pos:
        pos_a = np.concatenate(pos)
        pos_a = pos_a[clear.free(pos_a, 1.0)]
        add_trees(scene, pos_a, rng, bush=area.bushes)


@dataclass
class _RoadsideSites:
    """Seeded candidate sites along the car edges, before the built-up / clearance tests."""

    trees: list[np.ndarray] = field(default_factory=list)
    lamps: list[np.ndarray] = field(default_factory=list)
    lamp_dirs: list[np.ndarray] = field(default_factory=list)  # towards the road


def _roadside_sites(car_edges: list[Edge], rng: np.random.Generator) -> _RoadsideSites:
    """Trees 7-18 m apart, 3.5-10 m off the road; lamps every 30 m (not on motorways)."""
    sites = _RoadsideSites()
    for e in car_edges:
        if not any(ln.is_car for ln in e.lanes):
            continue
        right = e.lanes[0]
        pts = clean_polyline(right.shape)
        if len(pts) < 2:
            continue
        length = cumlen(pts)[-1]
        if length < 8.0:
            continue
        s = np.cumsum(rng.uniform(7.0, 18.0, int(length / 7.0) + 2))
        s = s[s < length - 2.0]
        off = rng.uniform(3.5, 10.0, len(s))
        for si, oi in zip(s, off, strict=True):
            sites.trees.append(right_of(pts, float(si), right.width / 2 + oi)[0])
        if e.road_type in ("motorway", "motorway_link"):
            continue
        phase = rng.uniform(0.0, 30.0)
        for si in np.arange(phase, length - 3.0, 30.0):
            p, d = right_of(pts, float(si), right.width / 2 + 0.9)
            sites.lamps.append(p)
            sites.lamp_dirs.append(np.array([-d[1], d[0]]))  # to the left, over the road
    return sites


def _lamp_sites(
    scene: SceneBuilder, osm_lamps: np.ndarray, sites: _RoadsideSites, built_up: _BuiltUp
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and arm directions of all lamps: the OSM ones, then the seeded ones kept."""
    lamps = [osm_lamps]
    dirs = [np.zeros((len(osm_lamps), 2))]
    if sites.lamps:
        lp = np.array(sites.lamps)
        keep = _keep_seeded_lamps(scene, lp, osm_lamps, built_up)
        lamps.append(lp[keep])
        dirs.append(np.array(sites.lamp_dirs)[keep])
    lamp_xy = np.concatenate(lamps)
    lamp_dir = np.concatenate(dirs)
    if len(osm_lamps):
        arms = _osm_lamp_arms(scene.car_edges, osm_lamps)
        if arms is not None:
            lamp_dir[: len(osm_lamps)] = arms
    return lamp_xy, lamp_dir


def _keep_seeded_lamps(
    scene: SceneBuilder, lp: np.ndarray, osm_lamps: np.ndarray, built_up: _BuiltUp
) -> np.ndarray:
    """Seeded lamps in built-up land, > 20 m from mapped lamps, not on a road or in a house."""
    keep = built_up.contains(lp)
    if len(osm_lamps):
        dist, _ = cKDTree(osm_lamps).query(lp, k=1)
        keep &= dist > 20.0
    for geoms in (scene.road_geoms, scene.footprints):
        if geoms:
            tree = shapely.STRtree(np.array(geoms, dtype=object))
            hit = tree.query(shapely.points(lp), predicate="intersects")
            keep[hit[0]] = False
    return keep


def _osm_lamp_arms(car_edges: list[Edge], osm_lamps: np.ndarray) -> np.ndarray | None:
    """Arm of each OSM lamp: towards the nearest car lane within 15 m, else none (zero)."""
    lane_pts = []
    for e in car_edges:
        for ln in e.lanes:
            if ln.is_car and len(ln.shape) >= 2:
                pts = clean_polyline(ln.shape)
                if len(pts) >= 2:
                    lane_pts.append(sample_along(pts, 2.0)[0])
    if not lane_pts:
        return None
    lp_all = np.concatenate(lane_pts)
    dist, idx = cKDTree(lp_all).query(osm_lamps, k=1)
    vec = lp_all[idx] - osm_lamps
    ln_ = np.maximum(np.hypot(vec[:, 0], vec[:, 1]), 1e-6)
    return np.where((dist < 15.0)[:, None], vec / ln_[:, None], 0.0)


# ------------------------------------------------------------------------- shapes


def add_trees(
    scene: SceneBuilder, pos: np.ndarray, rng: np.random.Generator, *, bush: bool = False
) -> None:
    """Trees as a trunk and an octagonal crown, both billboards facing the camera."""
    g = len(pos)
    if g == 0:
        return
    if bush:
        r = rng.uniform(0.7, 1.5, g)
        base = np.zeros(g)
    else:
        r = rng.uniform(1.8, 3.6, g)
        base = rng.uniform(1.6, 3.2, g)
    crown_col = rng.integers(len(_CROWNS), size=g)
    crown_mats = np.array([scene.mat(c, L.VEGETATION) for c in _CROWNS])[crown_col]
    cu, cz = ngon(8)
    u = r[:, None] * cu[None, :]
    z = base[:, None] + r[:, None] * (1.0 + 1.15 * cz[None, :])
    xyz, uu = billboard(pos, u, z)
    parts = []
    if not bush:
        tw = 0.16 + 0.04 * r
        tu = np.stack([-tw, tw, tw, -tw], axis=1)
        tz = np.stack([np.zeros(g), np.zeros(g), base + 0.5 * r, base + 0.5 * r], axis=1)
        txyz, tuu = billboard(pos, tu, tz)
        trunk_mat = np.full(g, scene.mat(_TRUNK_RGB, L.VEGETATION))
        parts.append(Part(txyz, trunk_mat, u=tuu, lod_f=2 * tw / 0.5))
    parts.append(Part(xyz, crown_mats, u=uu))
    scene.batches.append(Batch(pos, pos, r.astype(np.float32), parts))
    scene.stats["trees"] = scene.stats.get("trees", 0.0) + g


def add_lamps(scene: SceneBuilder, pos: np.ndarray, arm_dir: np.ndarray) -> None:
    """Street lamps: an 8 m pole billboard, an arm over the road and a lamp head."""
    g = len(pos)
    if g == 0:
        return
    pole_mat = np.full(g, scene.mat(_LAMP_POLE_RGB, L.POLE))
    head_mat = np.full(g, scene.mat(_LAMP_HEAD_RGB, L.POLE))
    pxyz, puu = pole_billboard(pos, 0.09, 8.0)
    has_arm = np.hypot(arm_dir[:, 0], arm_dir[:, 1]) > 0.5
    tip = pos + arm_dir * 1.8
    arm = vertical_quads(pos, tip, 7.85, 8.0)
    head = vertical_quads(pos + arm_dir * 1.2, tip, 7.7, 7.9)
    parts = [
        Part(pxyz, pole_mat, u=puu, lod_f=0.18 / 0.3),
        Part(arm, pole_mat, lod_f=0.15 / 0.5, mask=has_arm),
        Part(head, head_mat, lod_f=0.2 / 0.5, mask=has_arm),
    ]
    scene.batches.append(Batch(pos, pos, np.full(g, 2.0, np.float32), parts))
    scene.stats["street_lamps"] = float(g)
