"""The static 3D world seen by the front camera, built from a SUMO net and its OSM source.

Everything is in SUMO net coordinates (metres, x east, y north, z up; the net's own
offset), so the simulator's poses can be rendered without conversion. OSM lon/lat is
projected with the net's own projection (``sumolib`` ``convertLonLat2XY`` on the
``<location>`` of the net), which is what netconvert used when it built the net.

The scene has two stores, both bucketed into a square grid of ``cell_size_m`` cells
(CSR offsets per cell), so that a frame only touches geometry near the camera:

* ``GroundStore``: flat (z = 0) rings in draw layers (paved yards, green areas,
  sidewalks, road, markings; later layers paint over earlier ones). Each layer is the
  union of its polygons *per cell*, so the rings of one layer never overlap and a whole
  layer can be drawn with one even-odd ``cv2.fillPoly`` call (holes included).
* ``SolidStore``: vertical things as *groups* of convex polygons (a wall piece and its
  windows, a tree's trunk and crown, a traffic-light head and its lamps...). A group is
  the unit of culling and of painter's sorting; its polygons are drawn in stored order.
  A vertex may carry a billboard offset ``u`` (metres along the horizontal axis
  perpendicular to the view ray through the group anchor) for poles and trees.

The scene is plain numpy arrays and strings, so it pickles (cache it between runs).
Seeded choices (heights of buildings without tags, roadside trees, street lamps) come
from ``seed`` only, so the same inputs and seed give the same scene.

Labelling choices where Cityscapes has no train id or is ambiguous: the ground within
25 m of buildings is paved and labelled sidewalk (Cityscapes' "ground" is void); parking
areas, crosswalk surfaces, on-street bicycle lanes and street tram tracks are road;
stand-alone footways and cycleways are sidewalk; guard rails are fence; tree trunks,
hedges and bushes are vegetation; the backs of signs are traffic sign; street lamps
(pole, arm and head) are pole. Rail-only lanes and water are not drawn (terrain).

Limits: the world is flat (net z is ignored), so bridges and tunnels are drawn at
ground level and a building mapped over a road (a passage) stands on it.
"""

from __future__ import annotations

import itertools
import math
import re
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import cKDTree

from semdrive.osm import read_osm
from semdrive.sensors import labels as L

# SUMO vehicle classes that make a lane part of the road surface.
_ALL_VCLASSES = frozenset(
    [
        "private",
        "emergency",
        "authority",
        "army",
        "vip",
        "pedestrian",
        "passenger",
        "hov",
        "taxi",
        "bus",
        "coach",
        "delivery",
        "truck",
        "trailer",
        "motorcycle",
        "moped",
        "bicycle",
        "evehicle",
        "tram",
        "rail_urban",
        "rail",
        "rail_electric",
        "rail_fast",
        "ship",
        "container",
        "cable_car",
        "subway",
        "aircraft",
        "wheelchair",
        "scooter",
        "drone",
        "custom1",
        "custom2",
    ]
)
_CAR_VCLASSES = frozenset(
    [
        "private",
        "emergency",
        "authority",
        "army",
        "vip",
        "passenger",
        "hov",
        "taxi",
        "bus",
        "coach",
        "delivery",
        "truck",
        "trailer",
        "motorcycle",
        "moped",
        "evehicle",
        "custom1",
        "custom2",
    ]
)
_PED_VCLASSES = frozenset({"pedestrian", "wheelchair"})
_BIKE_VCLASSES = frozenset({"bicycle", "scooter"})
_TRAM_VCLASSES = frozenset({"tram"})
# Road types that get centre and edge lines (residential/service streets stay unmarked).
_MARKED_TYPES = frozenset(
    [
        "motorway",
        "motorway_link",
        "trunk",
        "trunk_link",
        "primary",
        "primary_link",
        "secondary",
        "secondary_link",
        "tertiary",
        "tertiary_link",
    ]
)
_GREEN_TAGS = {
    ("landuse", "grass"),
    ("landuse", "meadow"),
    ("landuse", "village_green"),
    ("landuse", "recreation_ground"),
    ("landuse", "forest"),
    ("landuse", "farmland"),
    ("natural", "grassland"),
    ("natural", "wood"),
    ("natural", "scrub"),
    ("natural", "heath"),
    ("leisure", "park"),
    ("leisure", "garden"),
}
_FOREST_TAGS = {("landuse", "forest"), ("natural", "wood")}
_PARK_TAGS = {("leisure", "park"), ("leisure", "garden"), ("landuse", "village_green")}
_SCRUB_TAGS = {("natural", "scrub")}
_BARRIERS = {
    "fence": (L.FENCE, 0.0, 1.3),
    "guard_rail": (L.FENCE, 0.45, 0.8),
    "wall": (L.WALL, 0.0, 1.6),
    "retaining_wall": (L.WALL, 0.0, 1.2),
    "city_wall": (L.WALL, 0.0, 3.0),
    "hedge": (L.VEGETATION, 0.0, 1.3),
}

GROUND_LAYERS: tuple[str, ...] = ("paved", "green", "sidewalk", "road", "marking")
_LAYER_STYLE = {  # colour, train id, LOD in metres of distance per pixel of focal length
    # yards, squares and courtyards around buildings: Cityscapes would call most of it
    # sidewalk (its "ground"/"parking" classes are void in the train ids)
    "paved": ((138, 136, 130), L.SIDEWALK, math.inf),
    "green": ((92, 128, 62), L.TERRAIN, math.inf),
    "sidewalk": ((158, 154, 148), L.SIDEWALK, math.inf),
    "road": ((84, 84, 88), L.ROAD, math.inf),
    # 0.12 m lines stop being drawn once they are under ~1/3 pixel wide.
    "marking": ((222, 222, 214), L.ROAD, 0.12 / 0.3),
}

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
_CROWNS = ((58, 108, 44), (48, 92, 38), (74, 118, 50), (44, 84, 36), (66, 100, 40))
_SUN = np.array([0.35, -0.94])  # horizontal direction towards the sun (south-ish)

LAMP_RED, LAMP_YELLOW, LAMP_GREEN = 0, 1, 2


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
        return _SceneBuilder(
            Path(net_path), None if osm_path is None else Path(osm_path), seed, cell_size_m
        ).build()

    @property
    def n_cells(self) -> int:
        return self.grid_shape[0] * self.grid_shape[1]

    def signal_head_keys(self) -> list[tuple[str, int]]:
        """``(tl_id, link_index)`` of every traffic-light head, in head order."""
        return list(zip(self.head_tl, self.head_link.tolist(), strict=True))


# --------------------------------------------------------------------------- parsing


@dataclass
class _Lane:
    id: str
    edge: str
    index: int
    width: float
    speed: float
    shape: np.ndarray  # (n, 2)
    allowed: frozenset[str]

    @property
    def is_car(self) -> bool:
        return bool(self.allowed & _CAR_VCLASSES)

    @property
    def is_ped_only(self) -> bool:
        return bool(self.allowed) and self.allowed <= _PED_VCLASSES

    @property
    def is_bike_or_ped(self) -> bool:
        return bool(self.allowed) and self.allowed <= (_PED_VCLASSES | _BIKE_VCLASSES)

    @property
    def is_tram(self) -> bool:
        return bool(self.allowed & _TRAM_VCLASSES)


@dataclass
class _Edge:
    id: str
    function: str
    from_node: str
    to_node: str
    type: str
    lanes: list[_Lane]


@dataclass
class _Net:
    location: dict[str, str]
    edges: dict[str, _Edge]
    lanes: dict[str, _Lane]
    junctions: list[tuple[str, str, np.ndarray, list[str]]]  # id, type, shape, incLanes
    tl_links: list[tuple[str, int, str, int, str]]  # from edge, from lane, tl, link, dir


def _parse_shape(text: str | None) -> np.ndarray:
    if not text:
        return np.zeros((0, 2))
    pts = [p.split(",") for p in text.split()]
    return np.asarray([(float(p[0]), float(p[1])) for p in pts], np.float64)


def _allowed(allow: str | None, disallow: str | None) -> frozenset[str]:
    if allow is not None:
        return frozenset(allow.split())
    if disallow is not None:
        return _ALL_VCLASSES - frozenset(disallow.split())
    return _ALL_VCLASSES


def _parse_net(path: Path) -> _Net:
    """Read the parts of a .net.xml the camera needs with one streaming XML pass."""
    location: dict[str, str] = {}
    edges: dict[str, _Edge] = {}
    lanes: dict[str, _Lane] = {}
    junctions: list[tuple[str, str, np.ndarray, list[str]]] = []
    tl_links: list[tuple[str, int, str, int, str]] = []
    for _, elem in ET.iterparse(str(path), events=("end",)):
        tag = elem.tag
        if tag == "edge":
            eid = elem.get("id", "")
            e = _Edge(
                eid,
                elem.get("function", "normal"),
                elem.get("from", ""),
                elem.get("to", ""),
                elem.get("type", ""),
                [],
            )
            if e.function != "internal":
                for le in elem.iter("lane"):
                    lane = _Lane(
                        le.get("id", ""),
                        eid,
                        int(le.get("index", "0")),
                        float(le.get("width", "3.2")),
                        float(le.get("speed", "13.9")),
                        _parse_shape(le.get("shape")),
                        _allowed(le.get("allow"), le.get("disallow")),
                    )
                    e.lanes.append(lane)
                    lanes[lane.id] = lane
                e.lanes.sort(key=lambda ln: ln.index)
                edges[eid] = e
            elem.clear()
        elif tag == "junction":
            jtype = elem.get("type", "")
            if jtype != "internal":
                junctions.append(
                    (
                        elem.get("id", ""),
                        jtype,
                        _parse_shape(elem.get("shape")),
                        elem.get("incLanes", "").split(),
                    )
                )
            elem.clear()
        elif tag == "connection":
            tl = elem.get("tl")
            if tl is not None and elem.get("linkIndex") is not None:
                tl_links.append(
                    (
                        elem.get("from", ""),
                        int(elem.get("fromLane", "0")),
                        tl,
                        int(elem.get("linkIndex", "0")),
                        elem.get("dir", "s"),
                    )
                )
            elem.clear()
        elif tag == "location":
            location = dict(elem.attrib)
        elif tag in ("tlLogic", "roundabout", "request"):
            elem.clear()
    return _Net(location, edges, lanes, junctions, tl_links)


@dataclass
class _Osm:
    """OSM features the scene uses, still in lon/lat (converted in one batch later)."""

    buildings: list[tuple[int, dict[str, str], list[np.ndarray], list[np.ndarray]]] = field(
        default_factory=list
    )
    areas: list[tuple[tuple[str, str], list[np.ndarray], list[np.ndarray]]] = field(
        default_factory=list
    )
    parking: list[tuple[list[np.ndarray], list[np.ndarray]]] = field(default_factory=list)
    lines: list[tuple[str, np.ndarray]] = field(default_factory=list)  # barrier / tree_row
    points: list[tuple[str, float, float, str]] = field(default_factory=list)


_POINT_TAGS = {
    ("natural", "tree"): "tree",
    ("highway", "street_lamp"): "street_lamp",
    ("highway", "give_way"): "give_way",
    ("highway", "stop"): "stop",
}


def _ring_lonlat(ring: Iterable) -> np.ndarray:
    return np.asarray([(n.lon, n.lat) for n in ring], np.float64)


def _read_osm(path: Path) -> _Osm:
    """Stream an .osm / .osm.pbf file with pyosmium (areas assembled from ways + relations)."""
    out = _Osm()
    area_keys = ("building", "landuse", "natural", "leisure", "amenity")
    for o in read_osm(path, area_keys=area_keys):
        tags = o.tags
        if o.is_node():
            for (k, v), kind in _POINT_TAGS.items():
                if tags.get(k) == v:
                    loc = o.location
                    if loc.valid():
                        out.points.append((kind, loc.lon, loc.lat, tags.get("direction", "")))
                    break
        elif o.is_way():
            kind = None
            barrier = tags.get("barrier")
            if barrier in _BARRIERS:
                kind = "barrier:" + barrier
            elif tags.get("natural") == "tree_row":
                kind = "tree_row"
            if kind is not None:
                pts = [(n.location.lon, n.location.lat) for n in o.nodes if n.location.valid()]
                if len(pts) >= 2:
                    out.lines.append((kind, np.asarray(pts, np.float64)))
        elif o.is_area():
            try:
                outers = []
                inners = []
                for outer in o.outer_rings():
                    outers.append(_ring_lonlat(outer))
                    inners.extend(_ring_lonlat(inner) for inner in o.inner_rings(outer))
            except Exception:  # rings with nodes outside a clipped extract
                continue
            if not outers:
                continue
            b = tags.get("building")
            if b is not None and b not in ("no", "roof", "carport", "canopy"):
                keep = {k: tags.get(k) for k in ("height", "building:levels", "roof:levels")}
                out.buildings.append(
                    (o.orig_id(), {k: v for k, v in keep.items() if v}, outers, inners)
                )
                continue
            if tags.get("amenity") == "parking":
                out.parking.append((outers, inners))
                continue
            for k in ("landuse", "natural", "leisure"):
                v = tags.get(k)
                if v is not None and (k, v) in _GREEN_TAGS:
                    out.areas.append(((k, v), outers, inners))
                    break
    return out


class _Projector:
    """Vectorised lon/lat -> net x/y with the net's own projection (via sumolib)."""

    def __init__(self, location: dict[str, str]) -> None:
        import sumolib

        self.net = sumolib.net.Net()
        self.ok = bool(location.get("projParameter")) and location.get("projParameter") != "!"
        if location:
            self.net.setLocation(
                location.get("netOffset", "0,0"),
                location.get("convBoundary", ""),
                location.get("origBoundary", ""),
                location.get("projParameter", "!"),
            )

    def __call__(self, lonlat: np.ndarray) -> np.ndarray:
        if len(lonlat) == 0:
            return np.zeros((0, 2))
        if not self.ok:
            raise ValueError("the net has no geo-projection; cannot place OSM features")
        x, y = self.net.convertLonLat2XY(lonlat[:, 0], lonlat[:, 1])
        return np.column_stack([np.asarray(x, np.float64), np.asarray(y, np.float64)])


def _project_all(proj: _Projector, arrays: list[np.ndarray]) -> list[np.ndarray]:
    """Project many lon/lat arrays with one pyproj call."""
    if not arrays:
        return []
    lens = [len(a) for a in arrays]
    xy = proj(np.concatenate(arrays, axis=0))
    return np.split(xy, np.cumsum(lens)[:-1])


# ------------------------------------------------------------------ polyline helpers


def _clean_polyline(pts: np.ndarray) -> np.ndarray:
    if len(pts) < 2:
        return pts
    keep = np.ones(len(pts), bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    return pts[keep]


def _offset_polyline(pts: np.ndarray, offset_m: float) -> np.ndarray:
    """Offset a polyline to its left by ``offset_m`` (negative = right), mitred joints."""
    d = np.diff(pts, axis=0)
    seg_len = np.hypot(d[:, 0], d[:, 1])
    n_seg = np.column_stack([-d[:, 1], d[:, 0]]) / seg_len[:, None]
    n_v = np.empty_like(pts)
    n_v[0] = n_seg[0]
    n_v[-1] = n_seg[-1]
    if len(pts) > 2:
        mid = n_seg[:-1] + n_seg[1:]
        mid /= np.maximum(np.hypot(mid[:, 0], mid[:, 1]), 1e-9)[:, None]
        cos_half = np.maximum(np.sum(mid * n_seg[1:], axis=1), 0.4)
        n_v[1:-1] = mid / cos_half[:, None]
    return pts + offset_m * n_v


def _cumlen(pts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])


def _interval_quads(pts: np.ndarray, s0: np.ndarray, s1: np.ndarray, width_m: float) -> np.ndarray:
    """Straight quads (k, 4, 2) covering the arc-length intervals [s0, s1] of a polyline."""
    cum = _cumlen(pts)
    a = np.column_stack([np.interp(s0, cum, pts[:, 0]), np.interp(s0, cum, pts[:, 1])])
    b = np.column_stack([np.interp(s1, cum, pts[:, 0]), np.interp(s1, cum, pts[:, 1])])
    d = b - a
    ln = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / ln[:, None] * (width_m / 2)
    return np.stack([a - n, b - n, b + n, a + n], axis=1)


def _dash_intervals(
    length_m: float, dash_m: float, gap_m: float, phase_m: float
) -> tuple[np.ndarray, np.ndarray]:
    s0 = np.arange(phase_m, length_m, dash_m + gap_m)
    s1 = np.minimum(s0 + dash_m, length_m)
    keep = s1 - s0 > 0.2 * dash_m
    return s0[keep], s1[keep]


def _point_at(pts: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and unit direction of a polyline at arc length ``s``."""
    cum = _cumlen(pts)
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(pts) - 2))
    d = pts[i + 1] - pts[i]
    ln = max(float(np.hypot(*d)), 1e-9)
    t = (s - cum[i]) / ln
    return pts[i] + t * d, d / ln


def _concat_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Indices of the concatenated ranges [starts[i], starts[i] + counts[i])."""
    counts = np.asarray(counts, np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(counts)
    rep = np.repeat(np.asarray(starts, np.int64) - (ends - counts), counts)
    return rep + np.arange(total, dtype=np.int64)


def _lane_polygons(centre_lines: Sequence[np.ndarray], widths_m: Sequence[float]) -> list:
    """Lane surfaces: centre lines buffered by half their width, flat ends, mitred joins."""
    lines = np.array([shapely.LineString(p) for p in centre_lines], dtype=object)
    polygons = shapely.buffer(
        lines, np.asarray(widths_m) / 2, cap_style="flat", join_style="mitre", mitre_limit=3.0
    )
    return polygons.tolist()


def _polygon(outer: np.ndarray, inners: Sequence[np.ndarray] = ()) -> shapely.Geometry | None:
    if len(outer) < 3:
        return None
    poly = shapely.Polygon(outer, [r for r in inners if len(r) >= 3])
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    return poly if not poly.is_empty else None


# ------------------------------------------------------------------------- building


@dataclass
class _Part:
    """One polygon of each of G groups, all with the same vertex count."""

    xyz: np.ndarray  # (G, n, 3)
    mat: np.ndarray  # (G,)
    normal: np.ndarray | None = None  # (G, 3); None = two-sided
    u: np.ndarray | None = None  # (G, n) billboard offsets
    lod_f: np.ndarray | float = math.inf
    lamp: np.ndarray | None = None
    mask: np.ndarray | None = None  # (G,) polygon present


@dataclass
class _Batch:
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    parts: list[_Part]


def _billboard(anchor: np.ndarray, u: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Billboard vertices: xyz at the anchor (G, n, 3) plus their offsets u (G, n)."""
    g = len(anchor)
    xyz = np.empty((g, u.shape[1], 3))
    xyz[:, :, 0] = anchor[:, None, 0]
    xyz[:, :, 1] = anchor[:, None, 1]
    xyz[:, :, 2] = z
    return xyz, u


def _ngon(n: int) -> tuple[np.ndarray, np.ndarray]:
    a = (np.arange(n) + 0.5) * (2 * np.pi / n)
    return np.cos(a), np.sin(a)


class _SceneBuilder:
    def __init__(
        self, net_path: Path, osm_path: Path | None, seed: int, cell_size_m: float
    ) -> None:
        self.net_path = net_path
        self.osm_path = osm_path
        self.seed = int(seed)
        self.cell = float(cell_size_m)
        self.mats: dict[tuple[tuple[int, ...], int], int] = {}
        self.batches: list[_Batch] = []
        self.ground: dict[str, list[shapely.Geometry]] = {k: [] for k in GROUND_LAYERS}
        self.heads: list[tuple[str, int, np.ndarray]] = []
        self.stats: dict[str, float] = {}

    # materials ----------------------------------------------------------------
    def mat(self, rgb: Sequence[float], label: int) -> int:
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

    def rng(self, stream: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, stream])

    # main ---------------------------------------------------------------------
    def build(self) -> StaticScene:
        t0 = time.perf_counter()
        net = _parse_net(self.net_path)
        self.stats["parse_net_s"] = time.perf_counter() - t0
        proj = _Projector(net.location)
        bnd = [float(v) for v in net.location.get("convBoundary", "0,0,0,0").split(",")]
        if bnd[2] <= bnd[0] or bnd[3] <= bnd[1]:
            allpts = np.concatenate([ln.shape for ln in net.lanes.values()] or [np.zeros((1, 2))])
            bnd = [*allpts.min(0).tolist(), *allpts.max(0).tolist()]
        margin = 250.0
        self.origin = np.array([bnd[0] - margin, bnd[1] - margin])
        self.nx = max(1, math.ceil((bnd[2] - bnd[0] + 2 * margin) / self.cell))
        self.ny = max(1, math.ceil((bnd[3] - bnd[1] + 2 * margin) / self.cell))

        t1 = time.perf_counter()
        osm = _read_osm(self.osm_path) if self.osm_path is not None else _Osm()
        self.stats["read_osm_s"] = time.perf_counter() - t1

        t1 = time.perf_counter()
        self._road_ground(net)
        buildings = self._buildings(osm, proj)
        if buildings:  # paved ground within 25 m of buildings, terrain elsewhere
            around = shapely.buffer(np.array(buildings, dtype=object), 25.0, quad_segs=2)
            self.ground["paved"].append(shapely.simplify(shapely.union_all(around), 1.0))
        self._areas(osm, proj)
        self._signals(net)
        self._yield_signs(osm, proj)
        self._barriers_and_rows(osm, proj)
        self._point_trees_and_lamps(osm, proj, buildings)
        self.stats["geometry_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        ground = self._tile_ground()
        self.stats["tile_ground_s"] = time.perf_counter() - t1
        solids, max_r = self._finalise_solids()
        mat_rgb = np.zeros((len(self.mats), 3), np.float32)
        mat_label = np.zeros(len(self.mats), np.uint8)
        for (rgb, label), i in self.mats.items():
            mat_rgb[i] = rgb
            mat_label[i] = label
        self.stats["build_s"] = time.perf_counter() - t0
        self.stats["ground_rings"] = float(len(ground.ring_layer))
        self.stats["ground_vertices"] = float(len(ground.xy))
        self.stats["solid_groups"] = float(len(solids.group_a))
        self.stats["solid_polygons"] = float(len(solids.poly_mat))
        self.stats["signal_heads"] = float(len(self.heads))
        return StaticScene(
            origin=self.origin,
            cell_size_m=self.cell,
            grid_shape=(self.nx, self.ny),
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

    # ground -------------------------------------------------------------------
    def _road_ground(self, net: _Net) -> None:
        """Road / sidewalk surfaces, lane markings, stop lines and zebra crossings."""
        road_lines, road_w, side_lines, side_w = [], [], [], []
        marks: list[np.ndarray] = []  # quads (k, 4, 2)
        solid_lines: list[np.ndarray] = []
        solid_w: list[float] = []
        car_pairs = {
            (e.from_node, e.to_node)
            for e in net.edges.values()
            if e.function == "normal" and any(ln.is_car for ln in e.lanes)
        }
        self.car_edges: list[_Edge] = []
        for e in net.edges.values():
            if e.function == "walkingarea":
                for ln in e.lanes:
                    p = _polygon(ln.shape)
                    if p is not None:
                        self.ground["sidewalk"].append(p)
                continue
            if e.function == "crossing":
                for ln in e.lanes:
                    pts = _clean_polyline(ln.shape)
                    if len(pts) < 2:
                        continue
                    road_lines.append(pts)
                    road_w.append(ln.width)
                    length = _cumlen(pts)[-1]
                    s0, s1 = _dash_intervals(length, 0.5, 0.5, 0.3)
                    if len(s0):
                        marks.append(_interval_quads(pts, s0, s1, max(ln.width - 0.6, 1.0)))
                continue
            has_car = any(ln.is_car for ln in e.lanes)
            for ln in e.lanes:
                pts = _clean_polyline(ln.shape)
                if len(pts) < 2:
                    continue
                if (
                    ln.is_car
                    or ln.is_tram
                    or (has_car and ln.is_bike_or_ped and not ln.is_ped_only)
                ):
                    road_lines.append(pts)
                    road_w.append(ln.width)
                elif ln.is_bike_or_ped:
                    side_lines.append(pts)
                    side_w.append(ln.width)
            if not has_car:
                continue
            self.car_edges.append(e)
            cars = [ln for ln in e.lanes if ln.is_car and len(_clean_polyline(ln.shape)) >= 2]
            if not cars:
                continue
            road_type = e.type.split("|")[0].split(".")[-1]
            marked = road_type in _MARKED_TYPES or (not e.type and cars[0].speed >= 13.8)
            for la, lb in itertools.pairwise(cars):
                if lb.index != la.index + 1:
                    continue
                pts = _offset_polyline(_clean_polyline(la.shape), la.width / 2)
                s0, s1 = _dash_intervals(_cumlen(pts)[-1], 3.0, 6.0, 1.5)
                if len(s0):
                    marks.append(_interval_quads(pts, s0, s1, 0.12))
            if not marked:
                continue
            right = cars[0]
            pts = _clean_polyline(right.shape)
            solid_lines.append(_offset_polyline(pts, -(right.width / 2 - 0.25)))
            solid_w.append(0.12)
            left = cars[-1]
            pts = _clean_polyline(left.shape)
            if (e.to_node, e.from_node) in car_pairs:
                if e.from_node < e.to_node:  # draw a two-way road's centre line once
                    line = _offset_polyline(pts, left.width / 2)
                    if len(cars) >= 2:
                        solid_lines.append(line)
                        solid_w.append(0.12)
                    else:
                        s0, s1 = _dash_intervals(_cumlen(line)[-1], 3.0, 9.0, 2.0)
                        if len(s0):
                            marks.append(_interval_quads(line, s0, s1, 0.12))
            else:
                solid_lines.append(_offset_polyline(pts, left.width / 2 - 0.25))
                solid_w.append(0.12)
        # stop lines at the end of every signal-controlled car lane
        stop_lanes = {f"{fe}_{fl}" for fe, fl, _, _, _ in net.tl_links}
        for lid in sorted(stop_lanes):
            ln = net.lanes.get(lid)
            if ln is None or not ln.is_car:
                continue
            pts = _clean_polyline(ln.shape)
            if len(pts) < 2:
                continue
            length = _cumlen(pts)[-1]
            if length < 1.5:
                continue
            marks.append(
                _interval_quads(
                    pts, np.array([length - 0.6]), np.array([length - 0.1]), ln.width - 0.3
                )
            )
        # junction areas: road where any incoming lane carries vehicles, else sidewalk
        for _jid, jtype, shape, inc in net.junctions:
            if len(shape) < 3 or jtype == "dead_end":
                continue
            inc_lanes = [net.lanes[i] for i in inc if i in net.lanes]
            if any(ln.is_car or ln.is_tram for ln in inc_lanes):
                layer = "road"
            elif inc_lanes and all(ln.is_bike_or_ped for ln in inc_lanes):
                layer = "sidewalk"
            else:
                continue
            p = _polygon(shape)
            if p is not None:
                self.ground[layer].append(p)
        for layer, centre_lines, widths in (
            ("road", road_lines, road_w),
            ("sidewalk", side_lines, side_w),
        ):
            if centre_lines:
                self.ground[layer].extend(_lane_polygons(centre_lines, widths))
        if solid_lines:
            lines = [shapely.LineString(p) for p in solid_lines if len(p) >= 2]
            self.ground["marking"].extend(
                shapely.buffer(np.array(lines, dtype=object), 0.06, cap_style="flat").tolist()
            )
        if marks:
            quads = np.concatenate(marks, axis=0)
            self.ground["marking"].extend(shapely.polygons(quads).tolist())
        self.road_geoms = list(self.ground["road"])
        self.walk_geoms = list(self.ground["sidewalk"])

    def _areas(self, osm: _Osm, proj: _Projector) -> None:
        """Green areas (terrain ground) with trees in parks and forests, parking as road."""
        rings = [r for _, o, i in osm.areas for r in (*o, *i)]
        rings += [r for o, i in osm.parking for r in (*o, *i)]
        xy = iter(_project_all(proj, rings))
        park_polys, forest_polys, scrub_polys = [], [], []
        for tag, outers, inners in osm.areas:
            o = [next(xy) for _ in outers]
            i = [next(xy) for _ in inners]
            for ring in o:
                p = _polygon(ring, i)  # inner rings are attached to every outer (rare)
                if p is None:
                    continue
                self.ground["green"].append(p)
                if tag in _FOREST_TAGS:
                    forest_polys.append(p)
                elif tag in _PARK_TAGS:
                    park_polys.append(p)
                elif tag in _SCRUB_TAGS:
                    scrub_polys.append(p)
        for outers, inners in osm.parking:
            o = [next(xy) for _ in outers]
            i = [next(xy) for _ in inners]
            for ring in o:
                p = _polygon(ring, i)
                if p is not None:
                    self.ground["road"].append(p)
        self.area_tree_sets = (
            (forest_polys, 1 / 60.0, 10),
            (park_polys, 1 / 350.0, 11),
            (scrub_polys, 1 / 45.0, 12),
        )

    def _tile_ground(self) -> GroundStore:
        """Union each layer per grid cell, so rings of a layer never overlap."""
        ix, iy = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        x0 = self.origin[0] + ix.ravel() * self.cell
        y0 = self.origin[1] + iy.ravel() * self.cell
        cell_id = ix.ravel() * self.ny + iy.ravel()
        boxes = shapely.box(x0, y0, x0 + self.cell, y0 + self.cell)
        all_rings: list[np.ndarray] = []
        all_cells: list[np.ndarray] = []
        all_layers: list[np.ndarray] = []
        all_counts: list[np.ndarray] = []
        for li, name in enumerate(GROUND_LAYERS):
            geoms = np.array(
                [g for g in self.ground[name] if g is not None and not g.is_empty], dtype=object
            )
            if len(geoms) == 0:
                continue
            bad = ~shapely.is_valid(geoms)
            if bad.any():
                geoms[bad] = shapely.make_valid(geoms[bad])
            geoms = geoms[shapely.area(geoms) > 1e-4]
            tree = shapely.STRtree(geoms)
            bi, gi = tree.query(boxes, predicate="intersects")
            if len(bi) == 0:
                continue
            pieces = shapely.intersection(geoms[gi], boxes[bi])
            order = np.argsort(bi, kind="stable")
            bi, pieces = bi[order], pieces[order]
            splits = np.flatnonzero(np.diff(bi)) + 1
            starts = np.concatenate([[0], splits])
            ends = np.concatenate([splits, [len(bi)]])
            merged = np.empty(len(starts), dtype=object)
            for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
                merged[k] = pieces[s] if e - s == 1 else shapely.union_all(pieces[s:e])
            cells = cell_id[bi[starts]]
            merged = shapely.simplify(merged, 0.02)
            parts, pidx = shapely.get_parts(merged, return_index=True)
            is_poly = shapely.get_type_id(parts) == 3
            parts, pidx = parts[is_poly], pidx[is_poly]
            keep = shapely.area(parts) > 0.005
            parts, pidx = parts[keep], pidx[keep]
            rings, ridx = shapely.get_rings(parts, return_index=True)
            coords, cidx = shapely.get_coordinates(rings, return_index=True)
            counts = np.bincount(cidx, minlength=len(rings))
            last = np.cumsum(counts) - 1
            keepv = np.ones(len(coords), bool)
            keepv[last] = False  # drop the closing vertex
            all_rings.append(coords[keepv])
            all_counts.append(counts - 1)
            all_cells.append(cells[pidx[ridx]])
            all_layers.append(np.full(len(rings), li, np.int16))
        style = [_LAYER_STYLE[n] for n in GROUND_LAYERS]
        layer_rgb = np.array([s[0] for s in style], np.float32)
        layer_label = np.array([s[1] for s in style], np.uint8)
        layer_lod = np.array([s[2] for s in style], np.float32)
        if not all_rings:
            return GroundStore(
                np.zeros((0, 2)),
                np.zeros(1, np.int64),
                np.zeros(0, np.int16),
                np.zeros(self.nx * self.ny + 1, np.int64),
                layer_rgb,
                layer_label,
                layer_lod,
            )
        counts = np.concatenate(all_counts)
        cells = np.concatenate(all_cells)
        layers = np.concatenate(all_layers)
        xy = np.concatenate(all_rings)
        rstart = np.concatenate([[0], np.cumsum(counts)])
        order = np.lexsort((layers, cells))  # by cell, then layer
        vidx = _concat_ranges(rstart[order], counts[order])
        counts, cells, layers = counts[order], cells[order], layers[order]
        cell_rstart = np.concatenate(
            [[0], np.cumsum(np.bincount(cells, minlength=self.nx * self.ny))]
        ).astype(np.int64)
        return GroundStore(
            xy=xy[vidx].astype(np.float64),
            ring_start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            ring_layer=layers.astype(np.int16),
            cell_rstart=cell_rstart,
            layer_rgb=layer_rgb,
            layer_label=layer_label,
            layer_lod_f=layer_lod,
        )

    # solids -------------------------------------------------------------------
    def _buildings(self, osm: _Osm, proj: _Projector) -> list[shapely.Geometry]:
        """Extruded OSM footprints: wall pieces of <= 3.6 m (a window bay) with windows."""
        rings = [r for _, _, o, i in osm.buildings for r in (*o, *i)]
        xy = iter(_project_all(proj, rings))
        rng = self.rng(1)
        seg_a, seg_b, seg_h, seg_col = [], [], [], []
        polys: list[shapely.Geometry] = []
        for _bid, tags, outers, inners in osm.buildings:
            o = [next(xy) for _ in outers]
            i = [next(xy) for _ in inners]
            height = _building_height(tags)
            h = height if height is not None else float(rng.uniform(6.0, 20.0))
            col = int(rng.integers(len(_FACADES)))
            for ring in o:
                p = _polygon(ring, i)
                if p is None:
                    continue
                for part in shapely.get_parts(p):
                    if part.geom_type != "Polygon" or part.area < 4.0:
                        continue
                    part = (
                        shapely.orient_polygons(part)
                        if hasattr(shapely, "orient_polygons")
                        else shapely.geometry.polygon.orient(part, 1.0)
                    )
                    polys.append(part)
                    for r in (part.exterior, *part.interiors):
                        c = np.asarray(r.coords)[:, :2]
                        seg_a.append(c[:-1])
                        seg_b.append(c[1:])
                        seg_h.append(np.full(len(c) - 1, h))
                        seg_col.append(np.full(len(c) - 1, col))
        self.stats["buildings"] = float(len(polys))
        if not seg_a:
            return polys
        a = np.concatenate(seg_a)
        b = np.concatenate(seg_b)
        h = np.concatenate(seg_h)
        col = np.concatenate(seg_col)
        length = np.hypot(*(b - a).T)
        ok = length > 0.05
        a, b, h, col, length = a[ok], b[ok], h[ok], col[ok], length[ok]
        n_piece = np.maximum(1, np.ceil(length / 3.6)).astype(int)
        rep = np.repeat(np.arange(len(a)), n_piece)
        k = np.arange(len(rep)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
        t0 = (k / n_piece[rep])[:, None]
        t1 = ((k + 1) / n_piece[rep])[:, None]
        pa = a[rep] + t0 * (b[rep] - a[rep])
        pb = a[rep] + t1 * (b[rep] - a[rep])
        ph = h[rep]
        pcol = col[rep]
        d = pb - pa
        plen = np.hypot(d[:, 0], d[:, 1])
        # exterior rings are counter-clockwise, holes clockwise: outward normal is on the right
        normal = np.column_stack([d[:, 1], -d[:, 0], np.zeros(len(d))]) / plen[:, None]
        g = len(pa)
        mats = np.empty(g, np.int64)
        for ci, rgb in enumerate(_FACADES):
            sel = pcol == ci
            if sel.any():
                mats[sel] = self.shaded_mats(rgb, L.BUILDING, normal[sel])
        wall = np.empty((g, 4, 3))
        wall[:, 0, :2], wall[:, 1, :2], wall[:, 2, :2], wall[:, 3, :2] = pa, pb, pb, pa
        wall[:, :2, 2] = 0.0
        wall[:, 2:, 2] = ph[:, None]
        parts = [_Part(wall, mats, normal, lod_f=math.inf)]
        win_mat = np.full(g, self.mat((62, 72, 88), L.BUILDING))
        out = normal[:, :2] * 0.03
        wa = pa + 0.22 * d + out
        wb = pa + 0.78 * d + out
        win_lod = 0.56 * plen / 2.5  # drawn while a window is >= 2.5 px wide
        for floor in range(12):
            z0, z1 = 1.0 + 3.2 * floor, 2.5 + 3.2 * floor
            mask = (z1 < ph - 0.5) & (plen > 1.8)
            if not mask.any():
                break
            win = np.empty((g, 4, 3))
            win[:, 0, :2], win[:, 1, :2], win[:, 2, :2], win[:, 3, :2] = wa, wb, wb, wa
            win[:, :2, 2] = z0
            win[:, 2:, 2] = z1
            parts.append(_Part(win, win_mat, normal, lod_f=win_lod, mask=mask))
        self.batches.append(_Batch(pa, pb, (plen / 2 + 0.1).astype(np.float32), parts))
        self.stats["building_wall_pieces"] = float(g)
        return polys

    def _barriers_and_rows(self, osm: _Osm, proj: _Projector) -> None:
        """Fences, walls, hedges and guard rails (two-sided) and tree rows from OSM ways."""
        xy = _project_all(proj, [pts for _, pts in osm.lines])
        seg_a, seg_b, kinds = [], [], []
        row_pts = []
        for (kind, _), p in zip(osm.lines, xy, strict=True):
            p = _clean_polyline(p)
            if len(p) < 2:
                continue
            if kind == "tree_row":
                length = _cumlen(p)[-1]
                s = np.arange(2.0, length, 8.0)
                cum = _cumlen(p)
                row_pts.append(
                    np.column_stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])])
                )
                continue
            seg_a.append(p[:-1])
            seg_b.append(p[1:])
            kinds.extend([kind.split(":", 1)[1]] * (len(p) - 1))
        self.tree_row_points = np.concatenate(row_pts) if row_pts else np.zeros((0, 2))
        if not seg_a:
            return
        a = np.concatenate(seg_a)
        b = np.concatenate(seg_b)
        kinds_arr = np.array(kinds)
        length = np.hypot(*(b - a).T)
        n_piece = np.maximum(1, np.ceil(length / 4.0)).astype(int)
        rep = np.repeat(np.arange(len(a)), n_piece)
        k = np.arange(len(rep)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
        t0 = (k / n_piece[rep])[:, None]
        t1 = ((k + 1) / n_piece[rep])[:, None]
        pa = a[rep] + t0 * (b[rep] - a[rep])
        pb = a[rep] + t1 * (b[rep] - a[rep])
        pk = kinds_arr[rep]
        g = len(pa)
        z0 = np.zeros(g)
        z1 = np.zeros(g)
        mats = np.zeros(g, np.int64)
        colours = {
            "fence": (118, 108, 92),
            "guard_rail": (170, 172, 176),
            "wall": (172, 166, 156),
            "retaining_wall": (150, 146, 140),
            "city_wall": (160, 150, 136),
            "hedge": (52, 96, 40),
        }
        for kind, (label, lo, hi) in _BARRIERS.items():
            sel = pk == kind
            z0[sel], z1[sel] = lo, hi
            mats[sel] = self.mat(colours[kind], label)
        quad = np.empty((g, 4, 3))
        quad[:, 0, :2], quad[:, 1, :2], quad[:, 2, :2], quad[:, 3, :2] = pa, pb, pb, pa
        quad[:, 0, 2] = quad[:, 1, 2] = z0
        quad[:, 2, 2] = quad[:, 3, 2] = z1
        plen = np.hypot(*(pb - pa).T)
        self.batches.append(
            _Batch(pa, pb, (plen / 2 + 0.1).astype(np.float32), [_Part(quad, mats)])
        )

    def _trees(self, pos: np.ndarray, rng: np.random.Generator, *, bush: bool = False) -> None:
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
        crown_mats = np.array([self.mat(c, L.VEGETATION) for c in _CROWNS])[crown_col]
        cu, cz = _ngon(8)
        u = r[:, None] * cu[None, :]
        z = base[:, None] + r[:, None] * (1.0 + 1.15 * cz[None, :])
        xyz, uu = _billboard(pos, u, z)
        parts = []
        if not bush:
            tw = 0.16 + 0.04 * r
            tu = np.stack([-tw, tw, tw, -tw], axis=1)
            tz = np.stack([np.zeros(g), np.zeros(g), base + 0.5 * r, base + 0.5 * r], axis=1)
            txyz, tuu = _billboard(pos, tu, tz)
            trunk_mat = np.full(g, self.mat((88, 70, 52), L.VEGETATION))
            parts.append(_Part(txyz, trunk_mat, u=tuu, lod_f=2 * tw / 0.5))
        parts.append(_Part(xyz, crown_mats, u=uu))
        self.batches.append(_Batch(pos, pos, r.astype(np.float32), parts))
        self.stats["trees"] = self.stats.get("trees", 0.0) + g

    def _point_trees_and_lamps(
        self, osm: _Osm, proj: _Projector, buildings: list[shapely.Geometry]
    ) -> None:
        """OSM trees and lamps, trees in parks/forests, seeded roadside trees and lamps."""
        pts_ll = np.array([(p[1], p[2]) for p in osm.points]).reshape(-1, 2)
        pts_xy = proj(pts_ll) if len(pts_ll) else np.zeros((0, 2))
        kinds = np.array([p[0] for p in osm.points])
        blocked_geoms = np.array(self.road_geoms + self.walk_geoms + buildings, dtype=object)
        blocked = shapely.STRtree(blocked_geoms) if len(blocked_geoms) else None
        bld_tree = shapely.STRtree(np.array(buildings, dtype=object)) if buildings else None

        def free(p: np.ndarray, clearance_m: float) -> np.ndarray:
            if blocked is None or len(p) == 0:
                return np.ones(len(p), bool)
            hit = blocked.query(shapely.points(p), predicate="dwithin", distance=clearance_m)
            ok = np.ones(len(p), bool)
            ok[hit[0]] = False
            return ok

        # built-up: 64 m cells within one cell of a building
        bcell = 64.0
        built: set[tuple[int, int]] = set()
        if buildings:
            cen = shapely.get_coordinates(shapely.centroid(np.array(buildings, dtype=object)))
            for cx, cy in np.floor((cen - self.origin) / bcell).astype(int):
                for dx in (-1, 0, 1):
                    for dy in (-1, 0, 1):
                        built.add((cx + dx, cy + dy))

        def is_built(p: np.ndarray) -> np.ndarray:
            c = np.floor((p - self.origin) / bcell).astype(int)
            return np.array([(int(a), int(b)) in built for a, b in c], bool).reshape(len(p))

        # trees from OSM nodes and rows
        osm_trees = np.concatenate([pts_xy[kinds == "tree"], self.tree_row_points])
        self._trees(osm_trees, self.rng(2))
        # trees inside forests / parks, bushes in scrub
        for polys, density, stream in self.area_tree_sets:
            rng = self.rng(stream)
            pos = []
            for p in polys:
                n = int(min(p.area * density, 20000))
                if n == 0:
                    continue
                x0, y0, x1, y1 = p.bounds
                frac = max(p.area / max((x1 - x0) * (y1 - y0), 1e-6), 0.05)
                m = int(n / frac) + 1
                cand = np.column_stack([rng.uniform(x0, x1, m), rng.uniform(y0, y1, m)])
                cand = cand[shapely.contains_xy(p, cand[:, 0], cand[:, 1])]
                pos.append(cand)
            if pos:
                pos_a = np.concatenate(pos)
                pos_a = pos_a[free(pos_a, 1.0)]
                self._trees(pos_a, rng, bush=stream == 12)
        # seeded roadside trees outside built-up areas, lamps inside them
        rng = self.rng(3)
        tree_pts, lamp_pts, lamp_dirs = [], [], []
        osm_lamps = pts_xy[kinds == "street_lamp"]
        for e in self.car_edges:
            road_type = e.type.split("|")[0].split(".")[-1]
            cars = [ln for ln in e.lanes if ln.is_car]
            if not cars:
                continue
            right = e.lanes[0]
            pts = _clean_polyline(right.shape)
            if len(pts) < 2:
                continue
            length = _cumlen(pts)[-1]
            if length < 8.0:
                continue
            s = np.cumsum(rng.uniform(7.0, 18.0, int(length / 7.0) + 2))
            s = s[s < length - 2.0]
            off = rng.uniform(3.5, 10.0, len(s))
            for si, oi in zip(s, off, strict=True):
                p, d = _point_at(pts, float(si))
                nrm = np.array([d[1], -d[0]])
                tree_pts.append(p + nrm * (right.width / 2 + oi))
            if road_type in ("motorway", "motorway_link"):
                continue
            phase = rng.uniform(0.0, 30.0)
            for si in np.arange(phase, length - 3.0, 30.0):
                p, d = _point_at(pts, float(si))
                nrm = np.array([d[1], -d[0]])
                lamp_pts.append(p + nrm * (right.width / 2 + 0.9))
                lamp_dirs.append(-nrm)
        if tree_pts:
            tp = np.array(tree_pts)
            tp = tp[~is_built(tp) & free(tp, 1.5)]
            self._trees(tp, self.rng(4))
        lamps = [osm_lamps]
        dirs = [np.zeros((len(osm_lamps), 2))]
        if lamp_pts:
            lp = np.array(lamp_pts)
            ld = np.array(lamp_dirs)
            keep = is_built(lp)
            if len(osm_lamps):
                dist, _ = cKDTree(osm_lamps).query(lp, k=1)
                keep &= dist > 20.0
            if self.road_geoms:
                road_tree = shapely.STRtree(np.array(self.road_geoms, dtype=object))
                hit = road_tree.query(shapely.points(lp), predicate="intersects")
                keep[hit[0]] = False
            if bld_tree is not None:
                hit = bld_tree.query(shapely.points(lp), predicate="intersects")
                keep[hit[0]] = False
            lamps.append(lp[keep])
            dirs.append(ld[keep])
        lamp_xy = np.concatenate(lamps)
        lamp_dir = np.concatenate(dirs)
        if len(osm_lamps):  # OSM lamps: arm towards the nearest car lane within 15 m
            lane_pts = []
            for e in self.car_edges:
                for ln in e.lanes:
                    if ln.is_car and len(ln.shape) >= 2:
                        pts = _clean_polyline(ln.shape)
                        if len(pts) < 2:
                            continue
                        cum = _cumlen(pts)
                        s = np.linspace(0, cum[-1], max(2, int(cum[-1] / 2.0) + 1))
                        lane_pts.append(
                            np.column_stack(
                                [np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])]
                            )
                        )
            if lane_pts:
                lp_all = np.concatenate(lane_pts)
                dist, idx = cKDTree(lp_all).query(osm_lamps, k=1)
                vec = lp_all[idx] - osm_lamps
                ln_ = np.maximum(np.hypot(vec[:, 0], vec[:, 1]), 1e-6)
                arm = np.where((dist < 15.0)[:, None], vec / ln_[:, None], 0.0)
                lamp_dir[: len(osm_lamps)] = arm
        self._lamps(lamp_xy, lamp_dir)

    def _lamps(self, pos: np.ndarray, arm_dir: np.ndarray) -> None:
        """Street lamps: an 8 m pole billboard, an arm over the road and a lamp head."""
        g = len(pos)
        if g == 0:
            return
        pole_mat = np.full(g, self.mat((112, 112, 118), L.POLE))
        head_mat = np.full(g, self.mat((150, 150, 155), L.POLE))
        pu = np.tile(np.array([-0.09, 0.09, 0.09, -0.09]), (g, 1))
        pz = np.tile(np.array([0.0, 0.0, 8.0, 8.0]), (g, 1))
        pxyz, puu = _billboard(pos, pu, pz)
        has_arm = np.hypot(arm_dir[:, 0], arm_dir[:, 1]) > 0.5
        tip = pos + arm_dir * 1.8
        arm = np.empty((g, 4, 3))
        arm[:, 0, :2], arm[:, 1, :2], arm[:, 2, :2], arm[:, 3, :2] = pos, tip, tip, pos
        arm[:, :2, 2] = 7.85
        arm[:, 2:, 2] = 8.0
        h0 = pos + arm_dir * 1.2
        head = np.empty((g, 4, 3))
        head[:, 0, :2], head[:, 1, :2], head[:, 2, :2], head[:, 3, :2] = h0, tip, tip, h0
        head[:, :2, 2] = 7.7
        head[:, 2:, 2] = 7.9
        parts = [
            _Part(pxyz, pole_mat, u=puu, lod_f=0.18 / 0.3),
            _Part(arm, pole_mat, lod_f=0.15 / 0.5, mask=has_arm),
            _Part(head, head_mat, lod_f=0.2 / 0.5, mask=has_arm),
        ]
        self.batches.append(_Batch(pos, pos, np.full(g, 2.0, np.float32), parts))
        self.stats["street_lamps"] = float(g)

    def _signals(self, net: _Net) -> None:
        """A head per signal-controlled car lane, on a roadside pole or over the lane."""
        by_lane: dict[str, list[tuple[int, str, str]]] = {}
        for fe, fl, tl, link, direction in net.tl_links:
            e = net.edges.get(fe)
            if e is None or e.function != "normal":
                continue
            by_lane.setdefault(f"{fe}_{fl}", []).append((link, tl, direction))
        by_edge: dict[str, list[_Lane]] = {}
        for lid in by_lane:
            ln = net.lanes.get(lid)
            if ln is not None and ln.is_car and len(_clean_polyline(ln.shape)) >= 2:
                by_edge.setdefault(ln.edge, []).append(ln)
        heads_pos, heads_dir, heads_z = [], [], []
        poles_pos, poles_h, arm_tip = [], [], []
        for eid in sorted(by_edge):
            e = net.edges[eid]
            lanes = sorted(by_edge[eid], key=lambda ln: ln.index)
            outer = e.lanes[0]
            opts = _clean_polyline(outer.shape)
            if len(opts) < 2:
                continue
            oend, od = _point_at(opts, _cumlen(opts)[-1])
            oright = np.array([od[1], -od[0]])
            pole = oend + oright * (outer.width / 2 + 0.7) - od * 0.3
            overhead = False
            far_tip = pole
            for k, ln in enumerate(lanes):
                links = sorted(by_lane[ln.id])
                primary = next((lk for lk in links if lk[2] == "s"), links[0])
                pts = _clean_polyline(ln.shape)
                end, d = _point_at(pts, _cumlen(pts)[-1])
                if k == 0 and ln.index == min(x.index for x in e.lanes if x.is_car):
                    pos = pole - d * 0.25
                    z = 2.9
                else:
                    pos = end - d * 0.3
                    z = 5.6
                    overhead = True
                    far_tip = pos
                self.heads.append((primary[1], int(primary[0]), np.array([*pos, z])))
                heads_pos.append(pos)
                heads_dir.append(d)
                heads_z.append(z)
            poles_pos.append(pole)
            poles_h.append(6.4 if overhead else 3.5)
            arm_tip.append(far_tip)
        if not heads_pos:
            return
        self._signal_heads(np.array(heads_pos), np.array(heads_dir), np.array(heads_z))
        pp = np.array(poles_pos)
        g = len(pp)
        ph = np.array(poles_h)
        pole_mat = np.full(g, self.mat((96, 98, 102), L.POLE))
        pu = np.tile(np.array([-0.08, 0.08, 0.08, -0.08]), (g, 1))
        pz = np.stack([np.zeros(g), np.zeros(g), ph, ph], axis=1)
        pxyz, puu = _billboard(pp, pu, pz)
        tip = np.array(arm_tip)
        arm = np.empty((g, 4, 3))
        arm[:, 0, :2], arm[:, 1, :2], arm[:, 2, :2], arm[:, 3, :2] = pp, tip, tip, pp
        arm[:, :2, 2] = 6.2
        arm[:, 2:, 2] = 6.35
        has_arm = np.hypot(*(tip - pp).T) > 0.5
        radius = (np.hypot(*(tip - pp).T) + 0.5).astype(np.float32)
        parts = [
            _Part(pxyz, pole_mat, u=puu, lod_f=0.16 / 0.3),
            _Part(arm, pole_mat, lod_f=0.15 / 0.4, mask=has_arm),
        ]
        # the arm makes the group long: anchor at the pole, segment to the tip for depth
        self.batches.append(_Batch(pp, pp, radius, parts))

    def _signal_heads(self, pos: np.ndarray, d: np.ndarray, zc: np.ndarray) -> None:
        """Housing box (front faces the approaching lane) with red/yellow/green lamps."""
        g = len(pos)
        first = len(self.heads) - g
        right = np.column_stack([d[:, 1], -d[:, 0]])
        hw, hd, hh = 0.2, 0.15, 0.55  # half width / depth / height of the housing
        box = _box_faces(pos, d, right, zc, hw, hd, hh)
        housing = self.mat((32, 33, 35), L.TRAFFIC_LIGHT)
        parts = [_Part(xyz, np.full(g, housing), nrm) for xyz, nrm in box]
        cu, cz = _ngon(8)
        front = pos - d * (hd + 0.02)
        for colour, dz in ((LAMP_RED, 0.33), (LAMP_YELLOW, 0.0), (LAMP_GREEN, -0.33)):
            r = 0.13
            xyz = np.empty((g, 8, 3))
            xyz[:, :, :2] = front[:, None, :] + r * cu[None, :, None] * right[:, None, :]
            xyz[:, :, 2] = (zc + dz)[:, None] + r * cz[None, :]
            off = self.mat(_LAMP_OFF[colour], L.TRAFFIC_LIGHT)
            lamp = (first + np.arange(g)) * 4 + colour
            nrm = np.column_stack([-d, np.zeros(g)])
            parts.append(_Part(xyz, np.full(g, off), nrm, lamp=lamp))
        self.batches.append(_Batch(pos, pos, np.full(g, 0.4, np.float32), parts))

    def _yield_signs(self, osm: _Osm, proj: _Projector) -> None:
        """OSM give_way / stop nodes: a sign on the right of the approach they belong to."""
        nodes = [p for p in osm.points if p[0] in ("give_way", "stop")]
        if not nodes:
            return
        xy = proj(np.array([(p[1], p[2]) for p in nodes]))
        # densified points of the rightmost car lane of every car edge
        samples, owner, along = [], [], []
        edges = [e for e in self.car_edges if any(ln.is_car for ln in e.lanes)]
        for k, e in enumerate(edges):
            ln = next(x for x in e.lanes if x.is_car)
            pts = _clean_polyline(ln.shape)
            if len(pts) < 2:
                continue
            cum = _cumlen(pts)
            s = np.linspace(0, cum[-1], max(2, int(cum[-1] / 1.0) + 1))
            samples.append(
                np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
            )
            owner.append(np.full(len(s), k))
            along.append(cum[-1] - s)  # distance still to go to the edge end
        if not samples:
            return
        tree = cKDTree(np.concatenate(samples))
        owner_a = np.concatenate(owner)
        togo = np.concatenate(along)
        pos, dirs, stop = [], [], []
        for (kind, _, _, direction), p in zip(nodes, xy, strict=True):
            idx = tree.query_ball_point(p, r=12.0)
            if not idx:
                continue
            best = None
            for i in idx:
                e = edges[owner_a[i]]
                if direction == "forward" and e.id.startswith("-"):
                    continue
                if direction == "backward" and not e.id.startswith("-"):
                    continue
                score = togo[i] + 2.0 * float(np.hypot(*(tree.data[i] - p)))
                if best is None or score < best[0]:
                    best = (score, e, i)
            if best is None:
                continue
            e = best[1]
            ln = next(x for x in e.lanes if x.is_car)
            pts = _clean_polyline(ln.shape)
            length = _cumlen(pts)[-1]
            at, d = _point_at(pts, max(length - togo[best[2]], 0.0))
            right = np.array([d[1], -d[0]])
            # beyond any sidewalk / bike lanes to the right of the rightmost car lane
            lateral = ln.width / 2 + 1.0 + sum(x.width for x in e.lanes if x.index < ln.index)
            pos.append(at + right * lateral)
            dirs.append(d)
            stop.append(kind == "stop")
        if not pos:
            return
        self._signs(np.array(pos), np.array(dirs), np.array(stop))
        self.stats["yield_signs"] = float(len(pos))

    def _signs(self, pos: np.ndarray, d: np.ndarray, is_stop: np.ndarray) -> None:
        g = len(pos)
        right = np.column_stack([d[:, 1], -d[:, 0]])
        pole = self.mat((120, 120, 124), L.POLE)
        pu = np.tile(np.array([-0.04, 0.04, 0.04, -0.04]), (g, 1))
        pz = np.tile(np.array([0.0, 0.0, 2.2, 2.2]), (g, 1))
        pxyz, puu = _billboard(pos, pu, pz)
        # an octagon for stop signs, a downward triangle (3 vertices padded to 8) for yield
        ou, oz = _ngon(8)
        ou, oz = ou * 0.38, oz * 0.38
        t_u = np.array([-0.45, 0.45, 0.0])
        t_z = np.array([0.26, 0.26, -0.52])
        tri_u = np.concatenate([t_u, np.full(5, t_u[-1])])
        tri_z = np.concatenate([t_z, np.full(5, t_z[-1])])
        centre_z = 2.4

        def face(scale: float, offset: float) -> np.ndarray:
            uu = np.where(is_stop[:, None], ou[None, :], tri_u[None, :]) * scale
            zz = np.where(is_stop[:, None], oz[None, :], tri_z[None, :]) * scale + centre_z
            base = pos - d * offset
            xyz = np.empty((g, 8, 3))
            xyz[:, :, :2] = base[:, None, :] + uu[:, :, None] * right[:, None, :]
            xyz[:, :, 2] = zz
            return xyz

        front_n = np.column_stack([-d, np.zeros(g)])
        back_n = -front_n
        red = self.mat((196, 28, 30), L.TRAFFIC_SIGN)
        white = self.mat((236, 236, 232), L.TRAFFIC_SIGN)
        back = self.mat((150, 152, 156), L.TRAFFIC_SIGN)
        parts = [
            _Part(pxyz, np.full(g, pole), u=puu, lod_f=0.08 / 0.3),
            _Part(face(1.0, 0.03), np.full(g, back), back_n),
            _Part(face(1.0, 0.05), np.full(g, red), front_n),
            _Part(face(0.55, 0.06), np.full(g, white), front_n, lod_f=0.4 / 1.5, mask=~is_stop),
        ]
        self.batches.append(_Batch(pos, pos, np.full(g, 0.6, np.float32), parts))

    # finalise -----------------------------------------------------------------
    def _finalise_solids(self) -> tuple[SolidStore, float]:
        """Flatten the batches into CSR arrays with the groups sorted by grid cell."""
        xyz_l, u_l, vcount_l, mat_l, nrm_l, pt_l, lod_l, lamp_l = ([] for _ in range(8))
        gcount_l, a_l, b_l, r_l = [], [], [], []
        vbase = 0
        vsrc_l = []
        for bt in self.batches:
            g = len(bt.a)
            present = np.stack(
                [p.mask if p.mask is not None else np.ones(g, bool) for p in bt.parts], axis=1
            )
            gi, ki = np.nonzero(present)  # row-major: by group, then part order
            part_vbase = []
            for p in bt.parts:
                part_vbase.append(vbase)
                n = p.xyz.shape[1]
                xyz_l.append(p.xyz.reshape(-1, 3))
                u_l.append(
                    p.u.reshape(-1).astype(np.float32)
                    if p.u is not None
                    else np.zeros(g * n, np.float32)
                )
                vbase += g * n
            nverts = np.array([p.xyz.shape[1] for p in bt.parts])
            vsrc_l.append(np.array(part_vbase)[ki] + gi * nverts[ki])
            vcount_l.append(nverts[ki])
            mats = np.stack([np.broadcast_to(np.asarray(p.mat), (g,)) for p in bt.parts])
            mat_l.append(mats[ki, gi])
            nrm = np.stack(
                [p.normal if p.normal is not None else np.zeros((g, 3)) for p in bt.parts]
            )
            nrm_l.append(nrm[ki, gi])
            pts = np.stack([p.xyz.mean(axis=1) for p in bt.parts])
            pt_l.append(pts[ki, gi])
            lods = np.stack(
                [np.broadcast_to(np.asarray(p.lod_f, np.float64), (g,)) for p in bt.parts]
            )
            lod_l.append(lods[ki, gi])
            lamps = np.stack([p.lamp if p.lamp is not None else np.full(g, -1) for p in bt.parts])
            lamp_l.append(lamps[ki, gi])
            gcount_l.append(present.sum(axis=1))
            a_l.append(bt.a)
            b_l.append(bt.b)
            r_l.append(bt.radius)
        ncell = self.nx * self.ny
        if not self.batches:
            z = np.zeros(0)
            return SolidStore(
                np.zeros((0, 3)),
                np.zeros(0, np.float32),
                np.zeros(1, np.int64),
                np.zeros(0, np.int32),
                np.zeros((0, 3), np.float32),
                np.zeros((0, 3)),
                z.astype(np.float32),
                np.zeros(0, np.int32),
                np.zeros(1, np.int64),
                np.zeros((0, 2)),
                np.zeros((0, 2)),
                z.astype(np.float32),
                np.zeros(ncell + 1, np.int64),
            ), 0.0
        xyz = np.concatenate(xyz_l)
        u = np.concatenate(u_l)
        vsrc = np.concatenate(vsrc_l)
        vcount = np.concatenate(vcount_l)
        mat = np.concatenate(mat_l)
        nrm = np.concatenate(nrm_l)
        pt = np.concatenate(pt_l)
        lod = np.concatenate(lod_l)
        lamp = np.concatenate(lamp_l)
        gcount = np.concatenate(gcount_l)
        a = np.concatenate(a_l)
        b = np.concatenate(b_l)
        radius = np.concatenate(r_l)
        gstart = np.concatenate([[0], np.cumsum(gcount)])[:-1]
        centre = (a + b) / 2
        cij = np.floor((centre - self.origin) / self.cell).astype(np.int64)
        inside = (cij[:, 0] >= 0) & (cij[:, 0] < self.nx) & (cij[:, 1] >= 0) & (cij[:, 1] < self.ny)
        inside &= gcount > 0
        cell = cij[:, 0] * self.ny + cij[:, 1]
        gsel = np.flatnonzero(inside)
        gorder = gsel[np.argsort(cell[gsel], kind="stable")]
        porder = _concat_ranges(gstart[gorder], gcount[gorder])
        vorder = _concat_ranges(vsrc[porder], vcount[porder])
        cell_counts = np.bincount(cell[gorder], minlength=ncell)
        store = SolidStore(
            xyz=xyz[vorder],
            u=u[vorder],
            poly_start=np.concatenate([[0], np.cumsum(vcount[porder])]).astype(np.int64),
            poly_mat=mat[porder].astype(np.int32),
            poly_normal=nrm[porder].astype(np.float32),
            poly_point=pt[porder],
            poly_lod_f=lod[porder].astype(np.float32),
            poly_lamp=lamp[porder].astype(np.int32),
            group_pstart=np.concatenate([[0], np.cumsum(gcount[gorder])]).astype(np.int64),
            group_a=a[gorder],
            group_b=b[gorder],
            group_radius=radius[gorder].astype(np.float32),
            cell_gstart=np.concatenate([[0], np.cumsum(cell_counts)]).astype(np.int64),
        )
        return store, float(radius.max()) if len(radius) else 0.0


_LAMP_OFF = {LAMP_RED: (62, 22, 20), LAMP_YELLOW: (62, 50, 16), LAMP_GREEN: (18, 50, 28)}
LAMP_LIT_RGB = {LAMP_RED: (255, 36, 28), LAMP_YELLOW: (255, 196, 24), LAMP_GREEN: (70, 255, 120)}
LAMP_OFF_RGB = _LAMP_OFF


def _box_faces(
    pos: np.ndarray,
    d: np.ndarray,
    right: np.ndarray,
    zc: np.ndarray,
    hw: float,
    hd: float,
    hh: float,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 4 side faces and the bottom face of boxes centred at pos (front faces -d)."""
    g = len(pos)
    z0 = (zc - hh)[:, None]
    z1 = (zc + hh)[:, None]
    faces = []
    for sd, sr in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if sd != 0:  # front (-d) / back (+d)
            c = pos + sd * hd * d
            p0, p1 = c - hw * right, c + hw * right
            nrm = sd * d
        else:
            c = pos + sr * hw * right
            p0, p1 = c - hd * d, c + hd * d
            nrm = sr * right
        xyz = np.empty((g, 4, 3))
        xyz[:, 0, :2], xyz[:, 1, :2], xyz[:, 2, :2], xyz[:, 3, :2] = p0, p1, p1, p0
        xyz[:, :2, 2] = z0
        xyz[:, 2:, 2] = z1
        faces.append((xyz, np.column_stack([nrm, np.zeros(g)])))
    bottom = np.empty((g, 4, 3))
    for k, (a, b) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        bottom[:, k, :2] = pos + a * hd * d + b * hw * right
    bottom[:, :, 2] = z0
    faces.append((bottom, np.tile(np.array([0.0, 0.0, -1.0]), (g, 1))))
    return faces


_NUM = re.compile(r"[-+]?\d*\.?\d+")


def _building_height(tags: dict[str, str]) -> float | None:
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
