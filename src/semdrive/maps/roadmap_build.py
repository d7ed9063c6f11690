"""Reading a road map's OSM data and building its flat arrays (see :mod:`semdrive.maps.roadmap`).

What of OSM a road map keeps: the drivable highway classes, the point features, how ``oneway``,
``maxspeed`` and access tags read. One pass over the file collects drivable *way runs* (pieces of
ways with node locations) and feature nodes; the build splits the runs at graph nodes into links
and directed edges, with their geometry, and places the features on the edges.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from semdrive.osm import read_osm

if TYPE_CHECKING:
    from semdrive.maps.roadmap import LocalProjection

#: Highway classes a car may drive on, main classes first, then the links.
DRIVABLE_HIGHWAYS: tuple[str, ...] = (
    "motorway",
    "trunk",
    "primary",
    "secondary",
    "tertiary",
    "unclassified",
    "residential",
    "living_street",
    "service",
    "motorway_link",
    "trunk_link",
    "primary_link",
    "secondary_link",
    "tertiary_link",
)

#: Point features kept from OSM nodes (the value of their ``highway`` tag).
FEATURE_KINDS: tuple[str, ...] = ("traffic_signals", "crossing", "give_way", "stop")

#: Per-class speed limit (km/h) used where a way has no usable ``maxspeed`` tag. These are rough
#: European urban/rural rules of thumb, not law; edges that get them have ``edge_maxspeed_source ==
#: MaxspeedSource.DEFAULT`` so consumers can tell them from tagged limits.
DEFAULT_MAXSPEED_KMH: dict[str, float] = {
    "motorway": 120.0,
    "trunk": 100.0,
    "primary": 80.0,
    "secondary": 60.0,
    "tertiary": 50.0,
    "unclassified": 50.0,
    "residential": 40.0,
    "living_street": 20.0,
    "service": 20.0,
    "motorway_link": 80.0,
    "trunk_link": 60.0,
    "primary_link": 50.0,
    "secondary_link": 50.0,
    "tertiary_link": 40.0,
}

#: Implicit speed-limit zones (``maxspeed=CC:zone``), km/h. Country-specific entries first; the
#: generic ``*:zone`` entries apply to any country not listed. NaN means "no limit".
ZONE_MAXSPEED_KMH: dict[str, float] = {
    "de:rural": 100.0,
    "de:motorway": math.nan,
    "at:rural": 100.0,
    "at:motorway": 130.0,
    "fr:rural": 80.0,
    "fr:motorway": 130.0,
    "it:rural": 90.0,
    "it:motorway": 130.0,
    "fi:rural": 80.0,
    "fi:motorway": 120.0,
    "ch:rural": 80.0,
    "ch:motorway": 120.0,
    "ch:trunk": 100.0,
    "*:urban": 50.0,
    "*:rural": 80.0,
    "*:trunk": 100.0,
    "*:motorway": 120.0,
    "*:living_street": 20.0,
    "*:pedestrian": 7.0,
    "*:bicycle_road": 30.0,
}

_MAXSPEED_NUMBER = re.compile(r"^(\d+(?:\.\d+)?)\s*(km/h|kmh|kph|mph|knots)?$")
_MAXSPEED_ZONE = re.compile(r"^([a-z]{2}):(.+)$")
_ZONE_NUMBER = re.compile(r"^zone:?(\d+)$")
_KMH_PER_UNIT = {None: 1.0, "km/h": 1.0, "kmh": 1.0, "kph": 1.0, "mph": 1.609344, "knots": 1.852}


class MaxspeedSource(IntEnum):
    """Where an edge's ``maxspeed_kmh`` came from."""

    TAG = 0  # a number in the maxspeed tag
    ZONE = 1  # an implicit zone code such as ``FI:urban`` or ``walk``
    UNLIMITED = 2  # ``maxspeed=none``: no limit; the value is NaN
    DEFAULT = 3  # no usable tag; the per-class default was filled in
    MISSING = 4  # no usable tag and no default for the class; the value is NaN


class NoDrivableRoadsError(ValueError):
    """The OSM file holds no drivable road, so no road map can be built from it."""


def parse_maxspeed(value: str | None) -> tuple[float, MaxspeedSource]:
    """Parse an OSM ``maxspeed`` value into km/h.

    Handles plain numbers ("50"), units ("30 mph", "50 km/h", "10 knots"), zone codes ("FI:urban",
    "DE:zone:30", "CH:rural"), "walk" (7 km/h) and "none" (NaN, UNLIMITED). Lists ("50;30") use
    their first entry. Anything else ("signals", "variable", garbage) is NaN, MISSING.
    """
    if value is None:
        return math.nan, MaxspeedSource.MISSING
    text = value.strip().lower()
    if ";" in text:
        text = text.split(";", 1)[0].strip()
    if not text:
        return math.nan, MaxspeedSource.MISSING
    if text == "none":
        return math.nan, MaxspeedSource.UNLIMITED
    if text == "walk":
        return 7.0, MaxspeedSource.ZONE
    m = _MAXSPEED_NUMBER.match(text)
    if m:
        return float(m.group(1)) * _KMH_PER_UNIT[m.group(2)], MaxspeedSource.TAG
    m = _MAXSPEED_ZONE.match(text)
    if m:
        country, zone = m.group(1), m.group(2)
        zm = _ZONE_NUMBER.match(zone)
        if zm:
            return float(zm.group(1)), MaxspeedSource.ZONE
        for key in (f"{country}:{zone}", f"*:{zone}"):
            if key in ZONE_MAXSPEED_KMH:
                kmh = ZONE_MAXSPEED_KMH[key]
                if math.isnan(kmh):
                    return kmh, MaxspeedSource.UNLIMITED
                return kmh, MaxspeedSource.ZONE
    return math.nan, MaxspeedSource.MISSING


def parse_oneway(tags: Mapping[str, str]) -> int:
    """Allowed travel direction of a way relative to its node order: +1, -1 or 0 (both ways).

    ``oneway=yes|true|1`` is +1, ``oneway=-1|reverse`` is -1, ``oneway=no|false|0`` is 0. Without a
    usable tag, roundabouts (``junction=roundabout|circular``) and motorways are one-way (+1), as
    the OSM wiki implies. ``reversible``/``alternating`` are treated as two-way.
    """
    value = tags.get("oneway", "").strip().lower()
    if value in ("yes", "true", "1"):
        return 1
    if value in ("-1", "reverse"):
        return -1
    if value in ("no", "false", "0"):
        return 0
    if tags.get("junction", "") in ("roundabout", "circular"):
        return 1
    if tags.get("highway", "") == "motorway":
        return 1
    return 0


def _is_closed_to_cars(tags: Mapping[str, str]) -> bool:
    """True when the most specific access tag (motorcar > motor_vehicle > vehicle > access) is "no".

    Private and destination roads stay in: cars do drive on them, and a recording may too.
    """
    for key in ("motorcar", "motor_vehicle", "vehicle", "access"):
        value = tags.get(key)
        if value is not None:
            return value.strip().lower() in ("no", "agricultural", "forestry", "discouraged")
    return False


@dataclass(frozen=True)
class PointFeatures:
    """OSM point features (traffic signals, crossings, give-way and stop signs).

    Per feature: ``kind`` (one of :data:`FEATURE_KINDS`), ``osm_id``, position (``x``, ``y``,
    ``lat``, ``lon``), ``node`` (graph node index it sits on, -1 if it is a shape point or off
    the road), ``on_road`` (it is a node of a drivable way), ``direction`` (the ``direction`` or
    ``<kind>:direction`` tag, e.g. "forward", "backward", "both", "" if absent: the travel
    direction the sign or light applies to, relative to the way) and ``crossing`` (the ``crossing``
    tag, e.g. "traffic_signals", "uncontrolled", "zebra", "" if absent; a signalised pedestrian
    crossing is often ``highway=crossing`` + ``crossing=traffic_signals``).

    Placements locate on-road features on the directed edges: for each row ``i``,
    ``placement_feature[i]`` sits on edge ``placement_edge[i]`` at ``placement_offset_m[i]`` from
    its start. A feature on a graph node is placed at the end of every edge into the node and the
    start of every edge out of it, so consumers walking a route should count a feature id once.
    """

    kind: np.ndarray  # str
    osm_id: np.ndarray  # int64
    x: np.ndarray
    y: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    node: np.ndarray  # int64, -1 if not a graph node
    on_road: np.ndarray  # bool
    direction: np.ndarray  # str
    crossing: np.ndarray  # str
    placement_feature: np.ndarray  # int64
    placement_edge: np.ndarray  # int64
    placement_offset_m: np.ndarray  # float64

    def __len__(self) -> int:
        return int(self.osm_id.size)

    def of_kind(self, kind: str) -> np.ndarray:
        """Indices of the features of one kind."""
        return np.flatnonzero(self.kind == kind)

    def placements_on(self, edges: np.ndarray | int) -> np.ndarray:
        """Placement row indices that lie on any of ``edges``."""
        return np.flatnonzero(np.isin(self.placement_edge, np.atleast_1d(edges)))


@dataclass
class WayRun:
    """A run of consecutive nodes with valid locations of one drivable OSM way."""

    way_id: int
    node_ids: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    highway: str
    oneway: int
    name: str
    maxspeed_fwd: tuple[float, MaxspeedSource]
    maxspeed_bwd: tuple[float, MaxspeedSource]


# ---------------------------------------------------------------------- OSM reading
def read_osm_roads(path: str, respect_access: bool) -> tuple[list[WayRun], list[dict[str, object]]]:
    """One pass over the file: drivable way runs with node locations, and feature nodes."""
    drivable = set(DRIVABLE_HIGHWAYS)
    kinds = set(FEATURE_KINDS)
    runs: list[WayRun] = []
    feature_rows: list[dict[str, object]] = []
    for obj in read_osm(path, key_filter=("highway",)):
        if obj.is_node():
            kind = obj.tags.get("highway")
            if kind in kinds and obj.location.valid():
                feature_rows.append(_feature_row(obj, kind))
        elif obj.is_way():
            tags = {t.k: t.v for t in obj.tags}
            highway = tags.get("highway", "")
            if highway not in drivable or tags.get("area") == "yes":
                continue
            if respect_access and _is_closed_to_cars(tags):
                continue
            runs.extend(_way_runs(obj, tags, highway))
    return runs, feature_rows


def _feature_row(node: Any, kind: str) -> dict[str, object]:
    """The fields of :class:`PointFeatures` that a feature node (pyosmium) gives by itself."""
    tags = node.tags
    direction = tags.get(f"{kind}:direction") or tags.get("direction") or ""
    return {
        "kind": kind,
        "osm_id": node.id,
        "lat": node.location.lat,
        "lon": node.location.lon,
        "direction": direction.strip().lower(),
        "crossing": (tags.get("crossing") or "").strip().lower(),
    }


def _way_runs(way: Any, tags: dict[str, str], highway: str) -> list[WayRun]:
    """The runs of a drivable way (pyosmium) between nodes missing from the extract (ways
    clipped at its border lose their outside nodes' locations)."""
    ids, lats, lons, valid = [], [], [], []
    for n in way.nodes:
        ids.append(n.ref)
        ok = n.location.valid()
        valid.append(ok)
        lats.append(n.location.lat if ok else math.nan)
        lons.append(n.location.lon if ok else math.nan)
    ids_a = np.asarray(ids, dtype=np.int64)
    lat_a = np.asarray(lats, dtype=np.float64)
    lon_a = np.asarray(lons, dtype=np.float64)
    valid_a = np.asarray(valid, dtype=bool)
    oneway = parse_oneway(tags)
    base = tags.get("maxspeed")
    fwd = parse_maxspeed(tags.get("maxspeed:forward", base))
    bwd = parse_maxspeed(tags.get("maxspeed:backward", base))
    bounds = np.flatnonzero(np.diff(np.concatenate([[0], valid_a.astype(np.int8), [0]])))
    return [
        WayRun(
            way_id=way.id,
            node_ids=ids_a[lo:hi],
            lat=lat_a[lo:hi],
            lon=lon_a[lo:hi],
            highway=highway,
            oneway=oneway,
            name=tags.get("name", ""),
            maxspeed_fwd=fwd,
            maxspeed_bwd=bwd,
        )
        for lo, hi in zip(bounds[::2], bounds[1::2], strict=True)
        if hi - lo >= 2
    ]


# ---------------------------------------------------------------------- building
def build_road_arrays(
    runs: list[WayRun],
    feature_rows: list[dict[str, object]],
    projection: LocalProjection,
    default_maxspeed_kmh: Mapping[str, float] | None,
) -> dict[str, Any]:
    """Split way runs at graph nodes into links and directed edges; place the point features.

    Returns the fields of :class:`~semdrive.maps.roadmap.RoadMap` but ``projection`` and
    ``source_path``, by name.
    """
    lengths = np.array([r.node_ids.size for r in runs])
    all_ids = np.concatenate([r.node_ids for r in runs])
    x_all, y_all = projection.to_xy(
        np.concatenate([r.lat for r in runs]), np.concatenate([r.lon for r in runs])
    )
    run_start = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    uniq, is_gn_id = _graph_node_ids(all_ids, run_start, lengths)
    gn_ids = uniq[is_gn_id]
    node_index_of_id = np.full(uniq.size, -1, dtype=np.int64)
    node_index_of_id[is_gn_id] = np.arange(gn_ids.size)
    node_x = np.zeros(gn_ids.size)
    node_y = np.zeros(gn_ids.size)
    all_node_idx = node_index_of_id[np.searchsorted(uniq, all_ids)]
    has = all_node_idx >= 0
    node_x[all_node_idx[has]] = x_all[has]
    node_y[all_node_idx[has]] = y_all[has]

    edges = _EdgeLists()
    defaults = default_maxspeed_kmh or {}
    for k, way_run in enumerate(runs):
        span = slice(run_start[k], run_start[k] + lengths[k])
        ids, xs, ys, nidx = all_ids[span], x_all[span], y_all[span], all_node_idx[span]
        for i, j in itertools.pairwise(np.flatnonzero(nidx >= 0)):
            if ids[i] == ids[j]:
                continue  # zero-length repeat of one node
            piece = _piece_polyline(xs[i : j + 1], ys[i : j + 1], ids[i : j + 1])
            if piece is not None:
                edges.add_link(way_run, int(nidx[i]), int(nidx[j]), *piece, defaults)
    if not edges.u:
        raise NoDrivableRoadsError("the drivable ways of the file have no usable geometry")

    geometry = _edge_geometry(edges.geo_xy, edges.geo_ids)
    edge_u = np.asarray(edges.u, dtype=np.int64)
    edge_v = np.asarray(edges.v, dtype=np.int64)
    edge_link = np.asarray(edges.link, dtype=np.int64)
    features = _place_features(
        feature_rows,
        projection,
        gn_ids,
        geometry["coords_osm_node"],
        geometry["coords_s_m"],
        geometry["edge_coord_ptr"],
        uniq,
    )
    return {
        "node_osm_id": gn_ids.astype(np.int64),
        "node_x": node_x,
        "node_y": node_y,
        "node_branch_count": _branch_count(edge_u, edge_v, edge_link, gn_ids.size),
        "edge_u": edge_u,
        "edge_v": edge_v,
        "edge_way_id": np.asarray(edges.way_id, dtype=np.int64),
        "edge_highway": np.asarray(edges.highway, dtype=str),
        "edge_name": np.asarray(edges.name, dtype=str),
        "edge_oneway": np.asarray(edges.oneway, dtype=bool),
        "edge_forward": np.asarray(edges.forward, dtype=bool),
        "edge_maxspeed_kmh": np.asarray(edges.maxspeed_kmh, dtype=np.float64),
        "edge_maxspeed_source": np.asarray(edges.maxspeed_source, dtype=np.int8),
        "edge_reverse": np.asarray(edges.reverse, dtype=np.int64),
        "edge_link": edge_link,
        **geometry,
        "features": features,
    }


def _graph_node_ids(
    all_ids: np.ndarray, run_start: np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique OSM node ids of the runs and which of them are graph nodes: run endpoints,
    nodes used more than once, and the middle vertex of every loop (a piece from a node back to
    itself), so that no edge is a self-loop."""
    uniq, counts = np.unique(all_ids, return_counts=True)
    is_gn_id = counts >= 2
    end_ids = np.concatenate([all_ids[run_start], all_ids[run_start + lengths - 1]])
    is_gn_id[np.searchsorted(uniq, end_ids)] = True
    changed = True
    while changed:  # a new graph node splits every run through it: look again
        changed = False
        for k in range(len(lengths)):
            ids = all_ids[run_start[k] : run_start[k] + lengths[k]]
            pos = np.flatnonzero(is_gn_id[np.searchsorted(uniq, ids)])
            same = ids[pos[1:]] == ids[pos[:-1]]
            for i, j in zip(pos[:-1][same], pos[1:][same], strict=True):
                if j - i >= 2:
                    is_gn_id[np.searchsorted(uniq, ids[(i + j) // 2])] = True
                    changed = True
    return uniq, is_gn_id


def _piece_polyline(
    xs: np.ndarray, ys: np.ndarray, ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """Polyline ``(n, 2)`` and OSM node ids of the piece of a way between two graph nodes,
    without repeated vertices (closer than 1 mm; the end vertices stay); None if it is shorter
    than 1 cm."""
    pxy = np.column_stack([xs, ys])
    pid = ids
    step = np.hypot(*np.diff(pxy, axis=0).T)
    keep = np.concatenate([[True], step > 1e-3])
    keep[-1] = True
    if keep.sum() < pxy.shape[0]:
        pxy, pid = pxy[keep], pid[keep]
        if pxy.shape[0] >= 3 and np.hypot(*(pxy[-1] - pxy[-2])) <= 1e-3:
            pxy = np.delete(pxy, -2, axis=0)
            pid = np.delete(pid, -2)
    if pxy.shape[0] < 2 or np.hypot(*np.diff(pxy, axis=0).T).sum() < 1e-2:
        return None
    return pxy, pid


@dataclass
class _EdgeLists:
    """The directed edges found so far, one list per edge field of the road map."""

    u: list[int] = field(default_factory=list)
    v: list[int] = field(default_factory=list)
    way_id: list[int] = field(default_factory=list)
    highway: list[str] = field(default_factory=list)
    name: list[str] = field(default_factory=list)
    oneway: list[bool] = field(default_factory=list)
    forward: list[bool] = field(default_factory=list)
    maxspeed_kmh: list[float] = field(default_factory=list)
    maxspeed_source: list[int] = field(default_factory=list)
    reverse: list[int] = field(default_factory=list)
    link: list[int] = field(default_factory=list)
    geo_xy: list[np.ndarray] = field(default_factory=list)
    geo_ids: list[np.ndarray] = field(default_factory=list)
    n_links: int = 0

    def add_link(
        self,
        run: WayRun,
        u: int,
        v: int,
        pxy: np.ndarray,
        pid: np.ndarray,
        default_maxspeed_kmh: Mapping[str, float],
    ) -> None:
        """One undirected road piece from graph node ``u`` to ``v`` (in the way's node order):
        a directed edge for each direction the way may be driven in."""
        directions = [d for d in (1, -1) if run.oneway in (0, d)]
        first_edge = len(self.u)
        for d in directions:
            speed, src = run.maxspeed_fwd if d == 1 else run.maxspeed_bwd
            if src == MaxspeedSource.MISSING and run.highway in default_maxspeed_kmh:
                speed, src = float(default_maxspeed_kmh[run.highway]), MaxspeedSource.DEFAULT
            self.u.append(u if d == 1 else v)
            self.v.append(v if d == 1 else u)
            self.way_id.append(run.way_id)
            self.highway.append(run.highway)
            self.name.append(run.name)
            self.oneway.append(run.oneway != 0)
            self.forward.append(d == 1)
            self.maxspeed_kmh.append(speed)
            self.maxspeed_source.append(int(src))
            self.link.append(self.n_links)
            self.geo_xy.append(pxy if d == 1 else pxy[::-1])
            self.geo_ids.append(pid if d == 1 else pid[::-1])
        if len(directions) == 2:
            self.reverse.extend([first_edge + 1, first_edge])
        else:
            self.reverse.append(-1)
        self.n_links += 1


def _edge_geometry(geo_xy: list[np.ndarray], geo_ids: list[np.ndarray]) -> dict[str, np.ndarray]:
    """The road map's flat geometry arrays from one polyline per edge, and each edge's length."""
    counts_v = np.array([g.shape[0] for g in geo_xy])
    coord_ptr = np.concatenate([[0], np.cumsum(counts_v)]).astype(np.int64)
    coords_xy = np.concatenate(geo_xy)
    coords_osm = np.concatenate(geo_ids)
    seg = np.hypot(*np.diff(coords_xy, axis=0).T)
    seg = np.concatenate([[0.0], seg])
    seg[coord_ptr[:-1]] = 0.0  # first vertex of each edge starts at s = 0
    cums = np.cumsum(seg)
    coords_s = cums - np.repeat(cums[coord_ptr[:-1]], counts_v)
    return {
        "edge_length_m": coords_s[coord_ptr[1:] - 1].copy(),
        "edge_coord_ptr": coord_ptr,
        "coords_xy": coords_xy,
        "coords_s_m": coords_s,
        "coords_osm_node": coords_osm.astype(np.int64),
    }


def _branch_count(
    edge_u: np.ndarray, edge_v: np.ndarray, edge_link: np.ndarray, n_nodes: int
) -> np.ndarray:
    """Number of links at each node (the two edges of a two-way road count once)."""
    link_first = np.ones(edge_link.size, dtype=bool)
    link_first[1:] = edge_link[1:] != edge_link[:-1]
    branch = np.bincount(edge_u[link_first], minlength=n_nodes) + np.bincount(
        edge_v[link_first], minlength=n_nodes
    )
    return branch.astype(np.int64)


def _place_features(
    rows: list[dict[str, object]],
    projection: LocalProjection,
    gn_ids: np.ndarray,
    coords_osm: np.ndarray,
    coords_s: np.ndarray,
    coord_ptr: np.ndarray,
    road_node_ids: np.ndarray,
) -> PointFeatures:
    """Tie each feature node to the graph node and the directed edges it lies on."""
    n = len(rows)
    osm_id = np.array([r["osm_id"] for r in rows], dtype=np.int64)
    lat = np.array([r["lat"] for r in rows], dtype=np.float64)
    lon = np.array([r["lon"] for r in rows], dtype=np.float64)
    x, y = projection.to_xy(lat, lon) if n else (np.zeros(0), np.zeros(0))
    pos = np.searchsorted(gn_ids, osm_id)
    pos_c = np.minimum(pos, max(gn_ids.size - 1, 0))
    node = np.where(gn_ids[pos_c] == osm_id, pos_c, -1) if n else np.zeros(0, dtype=np.int64)
    rpos = np.minimum(np.searchsorted(road_node_ids, osm_id), road_node_ids.size - 1)
    on_road = road_node_ids[rpos] == osm_id if n else np.zeros(0, dtype=bool)
    order = np.argsort(osm_id)
    sorted_ids = osm_id[order]
    if n:
        vpos = np.minimum(np.searchsorted(sorted_ids, coords_osm), n - 1)
        hit = sorted_ids[vpos] == coords_osm
    else:
        vpos = np.zeros(coords_osm.size, dtype=np.int64)
        hit = np.zeros(coords_osm.size, dtype=bool)
    vertex_edge = np.repeat(np.arange(coord_ptr.size - 1), np.diff(coord_ptr))
    return PointFeatures(
        kind=np.array([r["kind"] for r in rows], dtype=str).reshape(n),
        osm_id=osm_id,
        x=np.asarray(x, dtype=np.float64).reshape(n),
        y=np.asarray(y, dtype=np.float64).reshape(n),
        lat=lat,
        lon=lon,
        node=np.asarray(node, dtype=np.int64),
        on_road=np.asarray(on_road, dtype=bool),
        direction=np.array([r["direction"] for r in rows], dtype=str).reshape(n),
        crossing=np.array([r["crossing"] for r in rows], dtype=str).reshape(n),
        placement_feature=order[vpos[hit]].astype(np.int64),
        placement_edge=vertex_edge[hit].astype(np.int64),
        placement_offset_m=coords_s[hit].astype(np.float64),
    )
