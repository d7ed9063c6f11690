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
:mod:`semdrive.world.state`. Reading the OSM file and building these arrays (which tags count how)
is :mod:`semdrive.maps.roadmap_build`; this module holds the map and its queries.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import pyproj
import scipy.sparse as sp
import shapely

from semdrive.maps.roadmap_build import (
    DEFAULT_MAXSPEED_KMH,
    DRIVABLE_HIGHWAYS,
    NoDrivableRoadsError,
    PointFeatures,
    build_road_arrays,
    read_osm_roads,
)

if TYPE_CHECKING:
    import networkx as nx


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
    unknown or unlimited), ``edge_maxspeed_source``
    (:class:`~semdrive.maps.roadmap_build.MaxspeedSource`), ``edge_reverse`` (the opposite edge of
    a two-way road, -1 for one-way), ``edge_link`` (undirected piece).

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
        runs, feature_rows = read_osm_roads(path, respect_access)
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
        arrays = build_road_arrays(runs, feature_rows, projection, default_maxspeed_kmh)
        road_map = cls(projection=projection, **arrays)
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
        return self._edges_by_node(self.edge_u)

    @cached_property
    def _in_csr(self) -> tuple[np.ndarray, np.ndarray]:
        return self._edges_by_node(self.edge_v)

    def _edges_by_node(self, node_of_edge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CSR pointers per node and the edges sorted by node (stable), for O(1) adjacency."""
        order = np.argsort(node_of_edge, kind="stable")
        ptr = np.zeros(self.n_nodes + 1, dtype=np.int64)
        np.add.at(ptr, node_of_edge + 1, 1)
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
