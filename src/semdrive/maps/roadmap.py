"""Directed drivable road map built from OpenStreetMap data.

The road map is the common ground of map matching, the semantic ``here*`` features and the visual
map renders, so everything lives in flat numpy arrays indexed by *graph node* and *directed edge*:

* **Graph nodes** are OSM nodes where a drivable way ends or where two or more drivable ways (or one
  way twice) share a node. OSM shape points between them are not graph nodes; they only shape the
  geometry. Closed ways without another junction are split at their middle vertex so that no edge is
  a self-loop.
* **Directed edges** run from graph node ``edge_u`` to ``edge_v`` along a polyline in the local
  metric frame. A two-way OSM way piece gives two edges (``edge_reverse`` links them); a one-way
  piece gives one. The undirected piece both share is a *link* (``edge_link``): it is what the
  spatial index stores, and what intersections count.
* **Coordinates** are metres in a local transverse Mercator projection centred on the map
  (``x`` east, ``y`` north). Within a few tens of km of the centre its scale error is below 1e-5, so
  Euclidean distances in this frame stand in for great-circle distances.
* **Point features** (``highway=traffic_signals|crossing|give_way|stop``) keep their OSM node, their
  position and, for those on a drivable way, one *placement* ``(edge, offset_m)`` per directed edge
  that passes the node, so distances along a route reduce to offsets along its edges.

Headings are radians, mathematical convention (0 = east, counter-clockwise positive), as in
:mod:`semdrive.world.state`.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import pyproj
import scipy.sparse as sp
import shapely

from semdrive.osm import read_osm

if TYPE_CHECKING:
    import networkx as nx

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
class LocalProjection:
    """Local transverse Mercator frame (metres, x east, y north) around ``(lat0, lon0)``."""

    lat0: float
    lon0: float
    _fwd: pyproj.Transformer = field(init=False, repr=False, compare=False)
    _inv: pyproj.Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        crs = pyproj.CRS.from_proj4(
            f"+proj=tmerc +lat_0={self.lat0!r} +lon_0={self.lon0!r} +k=1 +x_0=0 +y_0=0 "
            "+ellps=WGS84 +units=m +no_defs"
        )
        object.__setattr__(self, "_fwd", pyproj.Transformer.from_crs(4326, crs, always_xy=True))
        object.__setattr__(self, "_inv", pyproj.Transformer.from_crs(crs, 4326, always_xy=True))

    @property
    def proj4(self) -> str:
        """The PROJ string of the frame, for tools that want to reproduce it."""
        return (
            f"+proj=tmerc +lat_0={self.lat0!r} +lon_0={self.lon0!r} +k=1 +x_0=0 +y_0=0 "
            "+ellps=WGS84 +units=m +no_defs"
        )

    def to_xy(
        self, lat: np.ndarray | float, lon: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees -> local metres. NaN in, NaN out."""
        x, y = self._fwd.transform(np.asarray(lon, dtype=np.float64), np.asarray(lat, np.float64))
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)

    def to_latlon(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Local metres -> WGS84 degrees ``(lat, lon)``. NaN in, NaN out."""
        lon, lat = self._inv.transform(np.asarray(x, dtype=np.float64), np.asarray(y, np.float64))
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)

    def __getstate__(self) -> dict[str, float]:
        return {"lat0": self.lat0, "lon0": self.lon0}

    def __setstate__(self, state: dict[str, float]) -> None:
        object.__setattr__(self, "lat0", state["lat0"])
        object.__setattr__(self, "lon0", state["lon0"])
        self.__post_init__()


@dataclass(frozen=True)
class EdgeCandidates:
    """Directed edges near query points, one row per (point, edge), sorted by point then distance.

    ``offset_m`` is the distance along the edge (from ``edge_u``) of the point's projection onto the
    edge, ``distance_m`` the distance from the point to that projection, ``proj_x``/``proj_y`` the
    projection itself. When an edge passes a point twice, the nearer approach is kept.
    """

    point: np.ndarray  # int64, index into the query arrays
    edge: np.ndarray  # int64, directed edge index
    offset_m: np.ndarray  # float64
    distance_m: np.ndarray  # float64
    proj_x: np.ndarray  # float64
    proj_y: np.ndarray  # float64

    def __len__(self) -> int:
        return int(self.point.size)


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
class _WayRun:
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


@dataclass(eq=False)
class RoadMap:
    """The directed drivable road network of an OSM file, with a spatial index.

    Build it with :meth:`from_osm`. All per-node arrays have length ``n_nodes``, all per-edge arrays
    ``n_edges``; ``-1`` marks "none" in index arrays.

    Nodes: ``node_osm_id``, ``node_x``/``node_y`` (m), ``node_lat``/``node_lon`` (deg),
    ``node_branch_count`` (number of road links at the node; a way passing through counts twice, so
    a T-junction has 3), ``node_is_intersection`` (``node_branch_count >= 3``).

    Edges: ``edge_u``/``edge_v`` (graph nodes), ``edge_length_m``, ``edge_way_id`` (OSM way),
    ``edge_highway`` (class, str), ``edge_name``, ``edge_oneway`` (the road is one-way),
    ``edge_forward`` (edge runs in the OSM way's node order), ``edge_maxspeed_kmh`` (NaN where
    unknown or unlimited), ``edge_maxspeed_source`` (:class:`MaxspeedSource`), ``edge_reverse`` (the
    opposite edge of a two-way road, -1 for one-way), ``edge_link`` (undirected piece).

    Geometry: edge ``e``'s polyline is ``coords_xy[edge_coord_ptr[e]:edge_coord_ptr[e + 1]]`` with
    along-edge distances ``coords_s_m`` (0 at ``edge_u``) and OSM node ids ``coords_osm_node``.
    """

    projection: LocalProjection
    node_osm_id: np.ndarray
    node_x: np.ndarray
    node_y: np.ndarray
    node_branch_count: np.ndarray
    edge_u: np.ndarray
    edge_v: np.ndarray
    edge_length_m: np.ndarray
    edge_way_id: np.ndarray
    edge_highway: np.ndarray
    edge_name: np.ndarray
    edge_oneway: np.ndarray
    edge_forward: np.ndarray
    edge_maxspeed_kmh: np.ndarray
    edge_maxspeed_source: np.ndarray
    edge_reverse: np.ndarray
    edge_link: np.ndarray
    edge_coord_ptr: np.ndarray
    coords_xy: np.ndarray
    coords_s_m: np.ndarray
    coords_osm_node: np.ndarray
    features: PointFeatures
    source_path: str = ""
    _index: _SegmentIndex = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._index = _SegmentIndex(self)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_osm(
        cls,
        path: str | os.PathLike[str],
        *,
        default_maxspeed_kmh: Mapping[str, float] | None = DEFAULT_MAXSPEED_KMH,
        respect_access: bool = True,
        origin_latlon: tuple[float, float] | None = None,
    ) -> RoadMap:
        """Read the drivable road network of an ``.osm.pbf`` or ``.osm`` (XML) file.

        ``default_maxspeed_kmh`` fills missing speed limits per highway class (``None`` leaves them
        NaN). ``respect_access`` drops ways closed to cars (``access=no``, ``motor_vehicle=no``...).
        ``origin_latlon`` fixes the centre of the local projection; by default it is the centre of
        the bounding box of the drivable roads. Raises :class:`NoDrivableRoadsError` when the file
        holds no drivable road and ``FileNotFoundError`` when it does not exist.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"OSM file not found: {path}")
        runs, feature_rows = _read_osm(path, respect_access)
        if not runs:
            raise NoDrivableRoadsError(
                f"{path} contains no drivable road (highway={'|'.join(DRIVABLE_HIGHWAYS)})"
            )
        all_lat = np.concatenate([r.lat for r in runs])
        all_lon = np.concatenate([r.lon for r in runs])
        if origin_latlon is None:
            origin_latlon = (
                0.5 * (all_lat.min() + all_lat.max()),
                0.5 * (all_lon.min() + all_lon.max()),
            )
        projection = LocalProjection(float(origin_latlon[0]), float(origin_latlon[1]))
        road_map = _build(runs, feature_rows, projection, default_maxspeed_kmh)
        road_map.source_path = path
        return road_map

    # ------------------------------------------------------------------ sizes and projection
    @property
    def n_nodes(self) -> int:
        return int(self.node_osm_id.size)

    @property
    def n_edges(self) -> int:
        return int(self.edge_u.size)

    @property
    def n_links(self) -> int:
        return int(self.edge_link.max()) + 1 if self.n_edges else 0

    def to_xy(
        self, lat: np.ndarray | float, lon: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees -> map metres ``(x, y)``."""
        return self.projection.to_xy(lat, lon)

    def to_latlon(
        self, x: np.ndarray | float, y: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Map metres -> WGS84 degrees ``(lat, lon)``."""
        return self.projection.to_latlon(x, y)

    @cached_property
    def node_lat(self) -> np.ndarray:
        return self.to_latlon(self.node_x, self.node_y)[0]

    @cached_property
    def node_lon(self) -> np.ndarray:
        return self.to_latlon(self.node_x, self.node_y)[1]

    @property
    def node_is_intersection(self) -> np.ndarray:
        return self.node_branch_count >= 3

    @property
    def intersection_nodes(self) -> np.ndarray:
        """Graph node indices where three or more road links meet."""
        return np.flatnonzero(self.node_is_intersection)

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the road geometry, metres."""
        lo = self.coords_xy.min(axis=0)
        hi = self.coords_xy.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    # ------------------------------------------------------------------ topology
    @cached_property
    def _out_csr(self) -> tuple[np.ndarray, np.ndarray]:
        order = np.argsort(self.edge_u, kind="stable")
        ptr = np.zeros(self.n_nodes + 1, dtype=np.int64)
        np.add.at(ptr, self.edge_u + 1, 1)
        return np.cumsum(ptr), order

    @cached_property
    def _in_csr(self) -> tuple[np.ndarray, np.ndarray]:
        order = np.argsort(self.edge_v, kind="stable")
        ptr = np.zeros(self.n_nodes + 1, dtype=np.int64)
        np.add.at(ptr, self.edge_v + 1, 1)
        return np.cumsum(ptr), order

    def out_edges(self, node: int) -> np.ndarray:
        """Directed edges leaving ``node``."""
        ptr, order = self._out_csr
        return order[ptr[node] : ptr[node + 1]]

    def in_edges(self, node: int) -> np.ndarray:
        """Directed edges entering ``node``."""
        ptr, order = self._in_csr
        return order[ptr[node] : ptr[node + 1]]

    @cached_property
    def graph(self) -> sp.csr_matrix:
        """Node x node sparse matrix of the shortest edge length (m) from row to column node.

        Feed it to :mod:`scipy.sparse.csgraph` (it is directed). Parallel edges collapse to the
        shortest one; :meth:`edge_between` names it.
        """
        key, first = self._pair_table
        u = key // self.n_nodes
        v = key % self.n_nodes
        w = self.edge_length_m[first]
        return sp.csr_matrix((w, (u, v)), shape=(self.n_nodes, self.n_nodes))

    @cached_property
    def _pair_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Sorted keys ``u * n_nodes + v`` and, per key, the shortest edge between the pair."""
        key = self.edge_u * self.n_nodes + self.edge_v
        order = np.lexsort((self.edge_length_m, key))
        key_sorted = key[order]
        first = np.ones(key_sorted.size, dtype=bool)
        first[1:] = key_sorted[1:] != key_sorted[:-1]
        return key_sorted[first], order[first]

    def edge_between(self, u: np.ndarray | int, v: np.ndarray | int) -> np.ndarray:
        """Shortest directed edge from node ``u`` to node ``v`` (vectorised), -1 where none."""
        keys, edges = self._pair_table
        q = np.asarray(u, dtype=np.int64) * self.n_nodes + np.asarray(v, dtype=np.int64)
        pos = np.searchsorted(keys, q)
        pos_c = np.minimum(pos, keys.size - 1)
        return np.where(keys[pos_c] == q, edges[pos_c], -1)

    def to_networkx(self) -> nx.MultiDiGraph:
        """The network as a networkx MultiDiGraph (node = graph node index, key = edge index)."""
        import networkx as nx

        g = nx.MultiDiGraph()
        for n in range(self.n_nodes):
            g.add_node(
                n, x=float(self.node_x[n]), y=float(self.node_y[n]), osm_id=int(self.node_osm_id[n])
            )
        for e in range(self.n_edges):
            g.add_edge(
                int(self.edge_u[e]),
                int(self.edge_v[e]),
                key=e,
                length=float(self.edge_length_m[e]),
                way_id=int(self.edge_way_id[e]),
                highway=str(self.edge_highway[e]),
            )
        return g

    # ------------------------------------------------------------------ geometry
    def edge_polyline(self, edge: int) -> np.ndarray:
        """``(n, 2)`` polyline of one edge in map metres, from ``edge_u`` to ``edge_v``."""
        return self.coords_xy[self.edge_coord_ptr[edge] : self.edge_coord_ptr[edge + 1]]

    def point_at(
        self, edges: np.ndarray | int, offsets_m: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position ``(x, y)`` and heading (rad) at ``offsets_m`` along ``edges`` (vectorised).

        Offsets are clipped to ``[0, edge_length_m]``. The heading is that of the polyline segment
        holding the point.
        """
        e = np.asarray(edges, dtype=np.int64)
        s = np.clip(np.asarray(offsets_m, dtype=np.float64), 0.0, self.edge_length_m[e])
        g = self._edge_base[e] + s
        idx = np.searchsorted(self._coord_gs, g, side="right") - 1
        idx = np.clip(idx, self.edge_coord_ptr[e], self.edge_coord_ptr[e + 1] - 2)
        a = self.coords_xy[idx]
        b = self.coords_xy[idx + 1]
        seg = self.coords_s_m[idx + 1] - self.coords_s_m[idx]
        t = (s - self.coords_s_m[idx]) / seg
        xy = a + (b - a) * t[..., None]
        heading = np.arctan2(b[..., 1] - a[..., 1], b[..., 0] - a[..., 0])
        return xy[..., 0], xy[..., 1], heading

    @cached_property
    def _edge_base(self) -> np.ndarray:
        # one metre of slack between edges keeps the global coordinate strictly increasing
        return np.concatenate([[0.0], np.cumsum(self.edge_length_m + 1.0)[:-1]])

    @cached_property
    def _coord_gs(self) -> np.ndarray:
        counts = np.diff(self.edge_coord_ptr)
        return self.coords_s_m + np.repeat(self._edge_base, counts)

    # ------------------------------------------------------------------ spatial queries
    def query_edges(
        self,
        x: np.ndarray,
        y: np.ndarray,
        radius_m: float,
        max_per_point: int | None = None,
    ) -> EdgeCandidates:
        """All directed edges within ``radius_m`` of each point ``(x[i], y[i])`` (vectorised).

        Returns one row per (point, edge) sorted by point, then distance; ``max_per_point`` keeps
        only the nearest ones per point (both directions of a two-way road count separately).
        Points with NaN coordinates get no rows.
        """
        return self._index.query(
            np.asarray(x, dtype=np.float64),
            np.asarray(y, dtype=np.float64),
            radius_m,
            max_per_point,
        )

    def __repr__(self) -> str:
        return (
            f"RoadMap({os.path.basename(self.source_path) or '<memory>'}: {self.n_nodes} nodes, "
            f"{self.n_edges} directed edges, {int(self.node_is_intersection.sum())} intersections, "
            f"{len(self.features)} point features)"
        )


class _SegmentIndex:
    """STRtree over the segments of every link (one geometry per undirected road piece)."""

    def __init__(self, road_map: RoadMap) -> None:
        rm = road_map
        n_links = rm.n_links
        # canonical edge of each link: its first directed edge; the other one is edge_reverse
        link_first = np.ones(rm.n_edges, dtype=bool)
        link_first[1:] = rm.edge_link[1:] != rm.edge_link[:-1]
        canon = np.flatnonzero(link_first)  # the first directed edge of each link
        assert canon.size == n_links
        self.link_edge = canon
        self.link_rev = rm.edge_reverse[canon]
        self.link_len = rm.edge_length_m[canon]
        starts = rm.edge_coord_ptr[canon]
        nseg = rm.edge_coord_ptr[canon + 1] - starts - 1
        total = int(nseg.sum())
        seg_link = np.repeat(np.arange(n_links), nseg)
        seg_first = np.repeat(np.cumsum(nseg) - nseg, nseg)
        a_idx = np.repeat(starts, nseg) + (np.arange(total) - seg_first)
        self.a = rm.coords_xy[a_idx]
        self.b = rm.coords_xy[a_idx + 1]
        self.s0 = rm.coords_s_m[a_idx]
        self.seg_link = seg_link
        self.n_links = n_links
        d = self.b - self.a
        self.d = d
        self.len2 = np.maximum((d * d).sum(axis=1), 1e-12)
        self.tree = shapely.STRtree(shapely.linestrings(np.stack([self.a, self.b], axis=1)))

    def query(
        self, x: np.ndarray, y: np.ndarray, radius_m: float, max_per_point: int | None
    ) -> EdgeCandidates:
        ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
        empty_i = np.zeros(0, dtype=np.int64)
        empty_f = np.zeros(0, dtype=np.float64)
        if ok.size == 0:
            return EdgeCandidates(empty_i, empty_i, empty_f, empty_f, empty_f, empty_f)
        pts = shapely.points(x[ok], y[ok])
        qi, si = self.tree.query(pts, predicate="dwithin", distance=float(radius_m))
        if qi.size == 0:
            return EdgeCandidates(empty_i, empty_i, empty_f, empty_f, empty_f, empty_f)
        px = x[ok][qi]
        py = y[ok][qi]
        a = self.a[si]
        d = self.d[si]
        t = ((px - a[:, 0]) * d[:, 0] + (py - a[:, 1]) * d[:, 1]) / self.len2[si]
        np.clip(t, 0.0, 1.0, out=t)
        cx = a[:, 0] + t * d[:, 0]
        cy = a[:, 1] + t * d[:, 1]
        dist = np.hypot(px - cx, py - cy)
        link = self.seg_link[si]
        s = self.s0[si] + t * np.sqrt(self.len2[si])
        # nearest segment per (point, link): one float sort on (point, link, distance)
        span = 2.0 * float(radius_m) + 1.0
        order = np.argsort((qi * self.n_links + link) * span + dist, kind="stable")
        qi, link, dist, s, cx, cy = (
            qi[order],
            link[order],
            dist[order],
            s[order],
            cx[order],
            cy[order],
        )
        keep = np.ones(qi.size, dtype=bool)
        keep[1:] = (qi[1:] != qi[:-1]) | (link[1:] != link[:-1])
        qi, link, dist, s, cx, cy = qi[keep], link[keep], dist[keep], s[keep], cx[keep], cy[keep]
        # expand each link into its directed edges
        rev = self.link_rev[link]
        has_rev = rev >= 0
        point = np.concatenate([qi, qi[has_rev]])
        edge = np.concatenate([self.link_edge[link], rev[has_rev]])
        off = np.concatenate([s, self.link_len[link[has_rev]] - s[has_rev]])
        dd = np.concatenate([dist, dist[has_rev]])
        px_ = np.concatenate([cx, cx[has_rev]])
        py_ = np.concatenate([cy, cy[has_rev]])
        order = np.argsort(point * span + dd, kind="stable")  # ties: forward edge first
        point, edge, off, dd, px_, py_ = (
            point[order],
            edge[order],
            off[order],
            dd[order],
            px_[order],
            py_[order],
        )
        if max_per_point is not None:
            start = np.ones(point.size, dtype=bool)
            start[1:] = point[1:] != point[:-1]
            group_start = np.maximum.accumulate(np.where(start, np.arange(point.size), 0))
            rank = np.arange(point.size) - group_start
            k = rank < max_per_point
            point, edge, off, dd, px_, py_ = point[k], edge[k], off[k], dd[k], px_[k], py_[k]
        return EdgeCandidates(ok[point], edge, off, dd, px_, py_)


# ---------------------------------------------------------------------- OSM reading and building
def _read_osm(path: str, respect_access: bool) -> tuple[list[_WayRun], list[dict[str, object]]]:
    """One pass over the file: drivable way runs with node locations, and feature nodes."""
    drivable = set(DRIVABLE_HIGHWAYS)
    kinds = set(FEATURE_KINDS)
    runs: list[_WayRun] = []
    feature_rows: list[dict[str, object]] = []
    for obj in read_osm(path, key_filter=("highway",)):
        if obj.is_node():
            kind = obj.tags.get("highway")
            if kind in kinds and obj.location.valid():
                tags = obj.tags
                direction = tags.get(f"{kind}:direction") or tags.get("direction") or ""
                feature_rows.append(
                    {
                        "kind": kind,
                        "osm_id": obj.id,
                        "lat": obj.location.lat,
                        "lon": obj.location.lon,
                        "direction": direction.strip().lower(),
                        "crossing": (tags.get("crossing") or "").strip().lower(),
                    }
                )
        elif obj.is_way():
            tags = {t.k: t.v for t in obj.tags}
            highway = tags.get("highway", "")
            if highway not in drivable or tags.get("area") == "yes":
                continue
            if respect_access and _is_closed_to_cars(tags):
                continue
            ids, lats, lons, valid = [], [], [], []
            for n in obj.nodes:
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
            # split at nodes missing from the extract (ways clipped at its border)
            bounds = np.flatnonzero(np.diff(np.concatenate([[0], valid_a.astype(np.int8), [0]])))
            for lo, hi in zip(bounds[::2], bounds[1::2], strict=True):
                if hi - lo >= 2:
                    runs.append(
                        _WayRun(
                            way_id=obj.id,
                            node_ids=ids_a[lo:hi],
                            lat=lat_a[lo:hi],
                            lon=lon_a[lo:hi],
                            highway=highway,
                            oneway=oneway,
                            name=tags.get("name", ""),
                            maxspeed_fwd=fwd,
                            maxspeed_bwd=bwd,
                        )
                    )
    return runs, feature_rows


def _build(
    runs: list[_WayRun],
    feature_rows: list[dict[str, object]],
    projection: LocalProjection,
    default_maxspeed_kmh: Mapping[str, float] | None,
) -> RoadMap:
    """Split way runs at graph nodes into links and directed edges; place the point features."""
    lengths = np.array([r.node_ids.size for r in runs])
    all_ids = np.concatenate([r.node_ids for r in runs])
    x_all, y_all = projection.to_xy(
        np.concatenate([r.lat for r in runs]), np.concatenate([r.lon for r in runs])
    )
    run_start = np.concatenate([[0], np.cumsum(lengths)[:-1]])

    # graph nodes: run endpoints and nodes used more than once
    uniq, counts = np.unique(all_ids, return_counts=True)
    is_gn_id = counts >= 2
    end_ids = np.concatenate([all_ids[run_start], all_ids[run_start + lengths - 1]])
    is_gn_id[np.searchsorted(uniq, end_ids)] = True

    # split loops (a piece from a node back to itself) at their middle vertex
    changed = True
    while changed:
        changed = False
        for k in range(len(runs)):
            ids = all_ids[run_start[k] : run_start[k] + lengths[k]]
            pos = np.flatnonzero(is_gn_id[np.searchsorted(uniq, ids)])
            same = ids[pos[1:]] == ids[pos[:-1]]
            for i, j in zip(pos[:-1][same], pos[1:][same], strict=True):
                if j - i >= 2:
                    is_gn_id[np.searchsorted(uniq, ids[(i + j) // 2])] = True
                    changed = True

    gn_ids = uniq[is_gn_id]
    node_index_of_id = np.full(uniq.size, -1, dtype=np.int64)
    node_index_of_id[is_gn_id] = np.arange(gn_ids.size)
    node_x = np.zeros(gn_ids.size)
    node_y = np.zeros(gn_ids.size)
    all_node_idx = node_index_of_id[np.searchsorted(uniq, all_ids)]
    has = all_node_idx >= 0
    node_x[all_node_idx[has]] = x_all[has]
    node_y[all_node_idx[has]] = y_all[has]

    e_u: list[int] = []
    e_v: list[int] = []
    e_way: list[int] = []
    e_hw: list[str] = []
    e_name: list[str] = []
    e_oneway: list[bool] = []
    e_fwd: list[bool] = []
    e_speed: list[float] = []
    e_src: list[int] = []
    e_rev: list[int] = []
    e_link: list[int] = []
    geo_xy: list[np.ndarray] = []
    geo_ids: list[np.ndarray] = []
    n_link = 0
    for k, r in enumerate(runs):
        lo = run_start[k]
        ids = all_ids[lo : lo + lengths[k]]
        xs = x_all[lo : lo + lengths[k]]
        ys = y_all[lo : lo + lengths[k]]
        nidx = all_node_idx[lo : lo + lengths[k]]
        pos = np.flatnonzero(nidx >= 0)
        for i, j in itertools.pairwise(pos):
            if ids[i] == ids[j]:
                continue  # zero-length repeat of one node
            pxy = np.column_stack([xs[i : j + 1], ys[i : j + 1]])
            pid = ids[i : j + 1]
            step = np.hypot(*np.diff(pxy, axis=0).T)
            keep = np.concatenate([[True], step > 1e-3])
            keep[-1] = True
            if keep.sum() < pxy.shape[0]:
                pxy, pid = pxy[keep], pid[keep]
                if pxy.shape[0] >= 3 and np.hypot(*(pxy[-1] - pxy[-2])) <= 1e-3:
                    pxy = np.delete(pxy, -2, axis=0)
                    pid = np.delete(pid, -2)
            if pxy.shape[0] < 2 or np.hypot(*np.diff(pxy, axis=0).T).sum() < 1e-2:
                continue
            directions = [d for d in (1, -1) if r.oneway in (0, d)]
            first_edge = len(e_u)
            for d in directions:
                u, v = (nidx[i], nidx[j]) if d == 1 else (nidx[j], nidx[i])
                speed, src = r.maxspeed_fwd if d == 1 else r.maxspeed_bwd
                defaults = default_maxspeed_kmh or {}
                if src == MaxspeedSource.MISSING and r.highway in defaults:
                    speed, src = float(defaults[r.highway]), MaxspeedSource.DEFAULT
                e_u.append(int(u))
                e_v.append(int(v))
                e_way.append(r.way_id)
                e_hw.append(r.highway)
                e_name.append(r.name)
                e_oneway.append(r.oneway != 0)
                e_fwd.append(d == 1)
                e_speed.append(speed)
                e_src.append(int(src))
                e_link.append(n_link)
                geo_xy.append(pxy if d == 1 else pxy[::-1])
                geo_ids.append(pid if d == 1 else pid[::-1])
            if len(directions) == 2:
                e_rev.extend([first_edge + 1, first_edge])
            else:
                e_rev.append(-1)
            n_link += 1

    if not e_u:
        raise NoDrivableRoadsError("the drivable ways of the file have no usable geometry")
    counts_v = np.array([g.shape[0] for g in geo_xy])
    coord_ptr = np.concatenate([[0], np.cumsum(counts_v)]).astype(np.int64)
    coords_xy = np.concatenate(geo_xy)
    coords_osm = np.concatenate(geo_ids)
    seg = np.hypot(*np.diff(coords_xy, axis=0).T)
    seg = np.concatenate([[0.0], seg])
    seg[coord_ptr[:-1]] = 0.0  # first vertex of each edge starts at s = 0
    cums = np.cumsum(seg)
    coords_s = cums - np.repeat(cums[coord_ptr[:-1]], counts_v)
    edge_len = coords_s[coord_ptr[1:] - 1].copy()

    edge_u = np.asarray(e_u, dtype=np.int64)
    edge_v = np.asarray(e_v, dtype=np.int64)
    edge_link = np.asarray(e_link, dtype=np.int64)
    # branch count: number of links at each node (links of two-way roads counted once)
    link_first = np.ones(edge_link.size, dtype=bool)
    link_first[1:] = edge_link[1:] != edge_link[:-1]
    branch = np.bincount(edge_u[link_first], minlength=gn_ids.size) + np.bincount(
        edge_v[link_first], minlength=gn_ids.size
    )

    features = _place_features(
        feature_rows, projection, gn_ids, coords_osm, coords_s, coord_ptr, uniq
    )
    return RoadMap(
        projection=projection,
        node_osm_id=gn_ids.astype(np.int64),
        node_x=node_x,
        node_y=node_y,
        node_branch_count=branch.astype(np.int64),
        edge_u=edge_u,
        edge_v=edge_v,
        edge_length_m=edge_len,
        edge_way_id=np.asarray(e_way, dtype=np.int64),
        edge_highway=np.asarray(e_hw, dtype=str),
        edge_name=np.asarray(e_name, dtype=str),
        edge_oneway=np.asarray(e_oneway, dtype=bool),
        edge_forward=np.asarray(e_fwd, dtype=bool),
        edge_maxspeed_kmh=np.asarray(e_speed, dtype=np.float64),
        edge_maxspeed_source=np.asarray(e_src, dtype=np.int8),
        edge_reverse=np.asarray(e_rev, dtype=np.int64),
        edge_link=edge_link,
        edge_coord_ptr=coord_ptr,
        coords_xy=coords_xy,
        coords_s_m=coords_s,
        coords_osm_node=coords_osm.astype(np.int64),
        features=features,
    )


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
