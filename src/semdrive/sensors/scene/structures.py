"""Layers of mapped OSM structures: buildings and their yards, green areas, barriers.

Buildings are extruded footprints cut into wall pieces of one window bay; the ground
within 25 m of them is paved (labelled sidewalk, as Cityscapes' "ground" is void).
Green areas are terrain and say where forests, parks and scrub get trees; parking is
road. Barriers are two-sided vertical strips (guard rails are fence, hedges vegetation).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import shapely

from semdrive.sensors import labels as L
from semdrive.sensors.scene.geometry import (
    clean_polyline,
    cumlen,
    points_at,
    polygon,
    split_segments,
    vertical_quads,
)
from semdrive.sensors.scene.layer import Batch, Part, RngStream
from semdrive.sensors.scene.sources import BARRIERS, project_all

if TYPE_CHECKING:
    from semdrive.sensors.scene.builder import SceneBuilder

_FACADES = (
    (205, 188, 152),
    (214, 204, 176),
    (182, 122, 92),
    (226, 221, 210),
    (168, 168, 163),
    (216, 182, 122),
    (150, 102, 82),
    (188, 190, 198),
    (200, 160, 130),
)
_WINDOW_RGB = (62, 72, 88)
_BARRIER_RGB = {
    "fence": (118, 108, 92),
    "guard_rail": (170, 172, 176),
    "wall": (172, 166, 156),
    "retaining_wall": (150, 146, 140),
    "city_wall": (160, 150, 136),
    "hedge": (52, 96, 40),
}
_FOREST_TAGS = {("landuse", "forest"), ("natural", "wood")}
_PARK_TAGS = {("leisure", "park"), ("leisure", "garden"), ("landuse", "village_green")}
_SCRUB_TAGS = {("natural", "scrub")}


class AreaTrees(NamedTuple):
    """Where the vegetation layer scatters trees (or bushes) inside mapped areas."""

    polygons: list[shapely.Geometry]
    per_m2: float
    stream: RngStream
    bushes: bool


def area_polygons(
    outers: Sequence[np.ndarray], inners: Sequence[np.ndarray], xy: Iterator[np.ndarray]
) -> list[shapely.Geometry]:
    """The polygons of one OSM area whose projected rings come next from ``xy``.

    Rings were projected outers first, then inners; the inner rings are attached to
    every outer ring (areas with several outers and holes are rare).
    """
    o = [next(xy) for _ in outers]
    i = [next(xy) for _ in inners]
    polys = (polygon(ring, i) for ring in o)
    return [p for p in polys if p is not None]


# ----------------------------------------------------------------------- buildings


@dataclass
class _WallRings:
    """Footprint ring segments with the height and facade colour of their building."""

    a: list[np.ndarray] = field(default_factory=list)
    b: list[np.ndarray] = field(default_factory=list)
    height: list[np.ndarray] = field(default_factory=list)
    facade: list[np.ndarray] = field(default_factory=list)

    def add_ring(self, coords: np.ndarray, height_m: float, facade: int) -> None:
        """Add a closed ring (first vertex repeated at the end)."""
        self.a.append(coords[:-1])
        self.b.append(coords[1:])
        self.height.append(np.full(len(coords) - 1, height_m))
        self.facade.append(np.full(len(coords) - 1, facade))


class Buildings:
    """Extruded OSM footprints: wall pieces of <= 3.6 m (a window bay) with windows.

    Leaves the footprints for the yards and for keeping trees and lamps out of houses.
    """

    def build(self, scene: SceneBuilder) -> None:
        footprints, rings = _footprints(scene)
        scene.footprints = footprints
        scene.stats["buildings"] = float(len(footprints))
        if rings.a:
            _walls(scene, rings)


def _footprints(scene: SceneBuilder) -> tuple[list[shapely.Geometry], _WallRings]:
    """Footprint polygons (exteriors counter-clockwise) and their rings with a height
    (tagged, or seeded) and a seeded facade colour per building."""
    buildings = scene.osm.buildings
    rings = [r for _, _, o, i in buildings for r in (*o, *i)]
    xy = iter(project_all(scene.proj, rings))
    rng = scene.rng(RngStream.BUILDING_LOOKS)
    footprints: list[shapely.Geometry] = []
    walls = _WallRings()
    for _bid, tags, outers, inners in buildings:
        polys = area_polygons(outers, inners, xy)
        height = building_height(tags)
        h = height if height is not None else float(rng.uniform(6.0, 20.0))
        facade = int(rng.integers(len(_FACADES)))
        for p in polys:
            for part in _standing_parts(p):
                footprints.append(part)
                for r in (part.exterior, *part.interiors):
                    walls.add_ring(np.asarray(r.coords)[:, :2], h, facade)
    return footprints, walls


def _standing_parts(footprint: shapely.Geometry) -> list[shapely.Polygon]:
    """The polygons of a footprint of at least 4 m², oriented (exterior counter-clockwise)."""
    parts = []
    for part in shapely.get_parts(footprint):
        if part.geom_type != "Polygon" or part.area < 4.0:
            continue
        parts.append(
            shapely.orient_polygons(part)
            if hasattr(shapely, "orient_polygons")
            else shapely.geometry.polygon.orient(part, 1.0)
        )
    return parts


def _walls(scene: SceneBuilder, rings: _WallRings) -> None:
    """Sun-shaded wall pieces, one-sided (facing out), each with its floors of windows."""
    a = np.concatenate(rings.a)
    b = np.concatenate(rings.b)
    h = np.concatenate(rings.height)
    facade = np.concatenate(rings.facade)
    ok = np.hypot(*(b - a).T) > 0.05
    rep, pa, pb = split_segments(a[ok], b[ok], 3.6)
    ph = h[ok][rep]
    d = pb - pa
    plen = np.hypot(d[:, 0], d[:, 1])
    # exterior rings are counter-clockwise, holes clockwise: outward normal is on the right
    normal = np.column_stack([d[:, 1], -d[:, 0], np.zeros(len(d))]) / plen[:, None]
    g = len(pa)
    mats = np.empty(g, np.int64)
    pfacade = facade[ok][rep]
    for ci, rgb in enumerate(_FACADES):
        sel = pfacade == ci
        if sel.any():
            mats[sel] = scene.shaded_mats(rgb, L.BUILDING, normal[sel])
    parts = [Part(vertical_quads(pa, pb, 0.0, ph), mats, normal, lod_f=math.inf)]
    parts += _windows(scene, pa, d, ph, normal)
    scene.batches.append(Batch(pa, pb, (plen / 2 + 0.1).astype(np.float32), parts))
    scene.stats["building_wall_pieces"] = float(g)


def _windows(
    scene: SceneBuilder, pa: np.ndarray, d: np.ndarray, ph: np.ndarray, normal: np.ndarray
) -> list[Part]:
    """One part per floor: a window on every wall piece tall and wide enough for it."""
    plen = np.hypot(d[:, 0], d[:, 1])
    win_mat = np.full(len(pa), scene.mat(_WINDOW_RGB, L.BUILDING))
    out = normal[:, :2] * 0.03
    wa = pa + 0.22 * d + out
    wb = pa + 0.78 * d + out
    win_lod = 0.56 * plen / 2.5  # drawn while a window is >= 2.5 px wide
    parts = []
    for floor in range(12):
        z0, z1 = 1.0 + 3.2 * floor, 2.5 + 3.2 * floor
        mask = (z1 < ph - 0.5) & (plen > 1.8)
        if not mask.any():
            break
        parts.append(
            Part(vertical_quads(wa, wb, z0, z1), win_mat, normal, lod_f=win_lod, mask=mask)
        )
    return parts


_NUM = re.compile(r"[-+]?\d*\.?\d+")


def building_height(tags: dict[str, str]) -> float | None:
    """Height from ``height`` (metres) or ``building:levels`` (3.2 m a level + 1 m)."""
    h = tags.get("height")
    if h:
        m = _NUM.search(h.replace(",", "."))
        if m:
            v = float(m.group())
            if "ft" in h or "'" in h:
                v *= 0.3048
            if 2.0 <= v <= 400.0:
                return v
    lv = tags.get("building:levels")
    if lv:
        m = _NUM.search(lv.replace(",", "."))
        if m:
            v = float(m.group())
            extra = 0.0
            rl = tags.get("roof:levels")
            if rl:
                mm = _NUM.search(rl)
                extra = 0.5 * float(mm.group()) if mm else 0.0
            if 0.5 <= v <= 120:
                return 3.2 * (v + extra) + 1.0
    return None


class BuildingYards:
    """Paved ground within 25 m of buildings (the ground elsewhere stays terrain)."""

    def build(self, scene: SceneBuilder) -> None:
        if scene.footprints:
            around = shapely.buffer(np.array(scene.footprints, dtype=object), 25.0, quad_segs=2)
            scene.ground["paved"].append(shapely.simplify(shapely.union_all(around), 1.0))


# ------------------------------------------------------------------ areas, barriers


class GreenAreas:
    """Green areas (terrain ground) with trees in parks and forests, parking as road."""

    def build(self, scene: SceneBuilder) -> None:
        osm = scene.osm
        rings = [r for _, o, i in osm.areas for r in (*o, *i)]
        rings += [r for o, i in osm.parking for r in (*o, *i)]
        xy = iter(project_all(scene.proj, rings))
        park_polys, forest_polys, scrub_polys = [], [], []
        for tag, outers, inners in osm.areas:
            for p in area_polygons(outers, inners, xy):
                scene.ground["green"].append(p)
                if tag in _FOREST_TAGS:
                    forest_polys.append(p)
                elif tag in _PARK_TAGS:
                    park_polys.append(p)
                elif tag in _SCRUB_TAGS:
                    scrub_polys.append(p)
        for outers, inners in osm.parking:
            scene.ground["road"].extend(area_polygons(outers, inners, xy))
        scene.area_trees = (
            AreaTrees(forest_polys, 1 / 60.0, RngStream.FOREST_TREES, bushes=False),
            AreaTrees(park_polys, 1 / 350.0, RngStream.PARK_TREES, bushes=False),
            AreaTrees(scrub_polys, 1 / 45.0, RngStream.SCRUB_BUSHES, bushes=True),
        )


class BarriersAndTreeRows:
    """Fences, walls, hedges and guard rails (two-sided) from OSM ways.

    Tree rows are OSM ways too and are projected with them; they only leave a planting
    point every 8 m for the vegetation layer.
    """

    def build(self, scene: SceneBuilder) -> None:
        lines = scene.osm.lines
        xy = project_all(scene.proj, [pts for _, pts in lines])
        seg_a, seg_b, kinds = [], [], []
        row_pts = []
        for (kind, _), p in zip(lines, xy, strict=True):
            p = clean_polyline(p)
            if len(p) < 2:
                continue
            if kind == "tree_row":
                cum = cumlen(p)
                row_pts.append(points_at(p, cum, np.arange(2.0, cum[-1], 8.0)))
                continue
            seg_a.append(p[:-1])
            seg_b.append(p[1:])
            kinds.extend([kind.split(":", 1)[1]] * (len(p) - 1))
        scene.tree_row_points = np.concatenate(row_pts) if row_pts else np.zeros((0, 2))
        if seg_a:
            _barriers(scene, np.concatenate(seg_a), np.concatenate(seg_b), np.array(kinds))


def _barriers(scene: SceneBuilder, a: np.ndarray, b: np.ndarray, kinds: np.ndarray) -> None:
    """Barrier segments as pieces of <= 4 m, at the height range of their kind."""
    rep, pa, pb = split_segments(a, b, 4.0)
    pk = kinds[rep]
    g = len(pa)
    z0 = np.zeros(g)
    z1 = np.zeros(g)
    mats = np.zeros(g, np.int64)
    for kind, (label, lo, hi) in BARRIERS.items():
        sel = pk == kind
        z0[sel], z1[sel] = lo, hi
        mats[sel] = scene.mat(_BARRIER_RGB[kind], label)
    plen = np.hypot(*(pb - pa).T)
    quads = vertical_quads(pa, pb, z0, z1)
    scene.batches.append(Batch(pa, pb, (plen / 2 + 0.1).astype(np.float32), [Part(quads, mats)]))
