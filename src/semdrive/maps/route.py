"""The matched route as one polyline with arc length, and each row's position along it.

The semantic features and the map renders look *along the route*: "the next traffic light on the
route", "the route heading 50 m ahead", "the past and the future route". The matcher gives each
chain of fixes a :class:`~semdrive.maps.match_result.Route` (its edge sequence) and each row a route
coordinate; this module turns that into a :class:`RoutePath` (vertices + arc length, so positions
ahead are one ``searchsorted`` away) and a :class:`RouteTrack` (which path each row is on, where).

A matched route ends where the recording ends, but a row near the end still needs 250 m of road
ahead. :meth:`RoutePath.from_edges` therefore *extends* the route beyond its last edge (and before
its first one, for the past route of the first rows) by the straightest continuation at every
node, never a U-turn, up to ``extend_ahead_m`` / ``extend_behind_m``. The extension is a guess of
where the car would go; ``matched_start_m``/``matched_end_m`` say which part was really driven.

Coordinates are the road map's metres (x east, y north); path coordinates ``s`` are metres along
the path from the start of ``edges[0]`` (the first extension edge, if any).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from semdrive.maps.match_result import MatchResult, RowMatch
from semdrive.maps.roadmap import RoadMap

#: Length (m) over which the heading of an arm at a node is measured (node -> point this far
#: along the edge). Short enough to be the arm's own direction, long enough to ignore the tiny
#: first segments OSM often has at junctions.
ARM_LENGTH_M = 10.0


def wrap_deg(angle_deg: np.ndarray | float) -> np.ndarray:
    """Wrap degrees into [-180, 180)."""
    return (np.asarray(angle_deg, dtype=np.float64) + 180.0) % 360.0 - 180.0


def wrap_rad(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


def compass_bearing_deg(heading_rad: np.ndarray | float) -> np.ndarray:
    """Mathematical heading (rad, 0 = east, counter-clockwise) -> compass bearing (deg, 0 = north,
    clockwise) in [0, 360), the convention of GPS receivers and of the ground truth files."""
    return (90.0 - np.degrees(np.asarray(heading_rad, dtype=np.float64))) % 360.0


def arm_headings(road_map: RoadMap, edges: np.ndarray, *, at_start: bool) -> np.ndarray:
    """Heading (rad) of each edge's arm at one of its nodes, measured over :data:`ARM_LENGTH_M`.

    ``at_start=True``: the direction leaving ``edge_u`` along the edge (an exit arm).
    ``at_start=False``: the direction arriving at ``edge_v`` along the edge (an entry arm).
    """
    e = np.asarray(edges, dtype=np.int64)
    length = road_map.edge_length_m[e]
    arm = np.minimum(ARM_LENGTH_M, length)
    if at_start:
        px, py, _ = road_map.point_at(e, arm)
        nx, ny = road_map.node_x[road_map.edge_u[e]], road_map.node_y[road_map.edge_u[e]]
        return np.arctan2(py - ny, px - nx)
    px, py, _ = road_map.point_at(e, length - arm)
    nx, ny = road_map.node_x[road_map.edge_v[e]], road_map.node_y[road_map.edge_v[e]]
    return np.arctan2(ny - py, nx - px)


def _straightest(
    road_map: RoadMap, candidates: np.ndarray, heading_rad: float, *, ahead: bool
) -> int:
    """The candidate edge whose arm deviates least from ``heading_rad`` (-1 when none)."""
    if candidates.size == 0:
        return -1
    h = arm_headings(road_map, candidates, at_start=ahead)
    return int(candidates[np.argmin(np.abs(wrap_rad(h - heading_rad)))])


def extend_edges(
    road_map: RoadMap, edges: np.ndarray, ahead_m: float, behind_m: float
) -> tuple[np.ndarray, int]:
    """Prepend/append the straightest continuation to an edge sequence.

    Returns the extended sequence and the number of edges prepended. Extension stops at dead ends,
    where the only way on is a U-turn, when an edge would repeat, or once the length is reached.
    """
    rm = road_map
    edges = np.asarray(edges, dtype=np.int64)
    after: list[int] = []
    seen = set(edges.tolist())
    last, total = int(edges[-1]), 0.0
    while total < ahead_m:
        out = rm.out_edges(int(rm.edge_v[last]))
        out = out[(out != rm.edge_reverse[last]) & ~np.isin(out, list(seen))]
        nxt = _straightest(rm, out, float(arm_headings(rm, [last], at_start=False)[0]), ahead=True)
        if nxt < 0:
            break
        after.append(nxt)
        seen.add(nxt)
        total += float(rm.edge_length_m[nxt])
        last = nxt
    before: list[int] = []
    first, total = int(edges[0]), 0.0
    while total < behind_m:
        inn = rm.in_edges(int(rm.edge_u[first]))
        inn = inn[(inn != rm.edge_reverse[first]) & ~np.isin(inn, list(seen))]
        prv = _straightest(rm, inn, float(arm_headings(rm, [first], at_start=True)[0]), ahead=False)
        if prv < 0:
            break
        before.append(prv)
        seen.add(prv)
        total += float(rm.edge_length_m[prv])
        first = prv
    before.reverse()
    out_edges = np.concatenate([np.asarray(before, np.int64), edges, np.asarray(after, np.int64)])
    return out_edges, len(before)


@dataclass(frozen=True)
class RoutePath:
    """A directed edge sequence as one polyline.

    ``edges[k]`` spans path coordinates ``[edge_start_m[k], edge_start_m[k] + edge_length)``; its
    end node is ``edge_node_v[k]`` at ``edge_end_m[k]``. ``xy``/``s_m`` are the vertices and their
    path coordinates (strictly increasing: the shared vertex of consecutive edges appears once).
    ``offset_m`` maps the matcher's route coordinate to the path: ``s = route_position + offset_m``.
    """

    road_map: RoadMap = field(repr=False)
    edges: np.ndarray
    edge_start_m: np.ndarray
    edge_end_m: np.ndarray
    edge_node_v: np.ndarray
    xy: np.ndarray
    s_m: np.ndarray
    seg_heading_rad: np.ndarray  # heading of segment i (xy[i] -> xy[i + 1])
    offset_m: float
    matched_start_m: float
    matched_end_m: float

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    @classmethod
    def from_edges(
        cls,
        road_map: RoadMap,
        edges: np.ndarray,
        *,
        extend_ahead_m: float = 320.0,
        extend_behind_m: float = 160.0,
    ) -> RoutePath:
        """Build the path of a driven edge sequence, extended ahead and behind (see module doc)."""
        rm = road_map
        driven = np.asarray(edges, dtype=np.int64)
        if driven.size == 0:
            raise ValueError("a route needs at least one edge")
        if extend_ahead_m > 0 or extend_behind_m > 0:
            all_edges, n_before = extend_edges(rm, driven, extend_ahead_m, extend_behind_m)
        else:
            all_edges, n_before = driven, 0
        length = rm.edge_length_m[all_edges]
        start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        ptr0 = rm.edge_coord_ptr[all_edges]
        ptr1 = rm.edge_coord_ptr[all_edges + 1]
        # vertices of every edge but its first (shared with the previous edge's last), plus the
        # very first vertex
        counts = ptr1 - ptr0 - 1
        first_of = np.repeat(np.cumsum(counts) - counts, counts)
        idx = np.repeat(ptr0 + 1, counts) + (np.arange(int(counts.sum())) - first_of)
        idx = np.concatenate([[ptr0[0]], idx])
        xy = rm.coords_xy[idx]
        s = np.concatenate([[0.0], rm.coords_s_m[idx[1:]] + np.repeat(start, counts)])
        keep = np.concatenate([[True], np.diff(s) > 1e-6])
        xy, s = xy[keep], s[keep]
        d = np.diff(xy, axis=0)
        offset = float(start[n_before])
        return cls(
            road_map=rm,
            edges=all_edges,
            edge_start_m=start,
            edge_end_m=start + length,
            edge_node_v=rm.edge_v[all_edges],
            xy=xy,
            s_m=s,
            seg_heading_rad=np.arctan2(d[:, 1], d[:, 0]),
            offset_m=offset,
            matched_start_m=offset,
            matched_end_m=float(
                start[n_before + driven.size - 1] + length[n_before + driven.size - 1]
            ),
        )

    # ------------------------------------------------------------------ queries (vectorised)
    def _segment(self, s: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.s_m, s, side="right") - 1, 0, self.s_m.size - 2)

    def point_at(self, s_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` at path coordinates (clipped to the path; NaN in, NaN out)."""
        s = np.asarray(s_m, dtype=np.float64)
        sc = np.clip(np.nan_to_num(s, nan=0.0), 0.0, self.length_m)
        i = self._segment(sc)
        t = (sc - self.s_m[i]) / (self.s_m[i + 1] - self.s_m[i])
        x = self.xy[i, 0] + t * (self.xy[i + 1, 0] - self.xy[i, 0])
        y = self.xy[i, 1] + t * (self.xy[i + 1, 1] - self.xy[i, 1])
        bad = ~np.isfinite(s)
        return np.where(bad, np.nan, x), np.where(bad, np.nan, y)

    def heading_at(self, s_m: np.ndarray | float) -> np.ndarray:
        """Heading (rad, 0 = east, counter-clockwise) of the segment holding each position; at a
        vertex, the segment that starts there. NaN outside ``[0, length_m]``."""
        s = np.asarray(s_m, dtype=np.float64)
        inside = np.isfinite(s) & (s >= 0.0) & (s <= self.length_m)
        h = self.seg_heading_rad[self._segment(np.nan_to_num(s, nan=0.0))]
        return np.where(inside, h, np.nan)

    def edge_index_at(self, s_m: np.ndarray | float) -> np.ndarray:
        """Index into ``edges`` of the edge holding each position (clipped to the path)."""
        s = np.nan_to_num(np.asarray(s_m, dtype=np.float64), nan=0.0)
        k = np.searchsorted(self.edge_start_m, s, side="right") - 1
        return np.clip(k, 0, self.edges.size - 1)

    def polyline(self, s0_m: float, s1_m: float) -> np.ndarray:
        """Vertices of the path between two path coordinates, with interpolated end points."""
        s0 = min(max(s0_m, 0.0), self.length_m)
        s1 = min(max(s1_m, 0.0), self.length_m)
        if s1 <= s0:
            return np.zeros((0, 2))
        i0 = int(np.searchsorted(self.s_m, s0, side="right"))
        i1 = int(np.searchsorted(self.s_m, s1, side="left"))
        ends = np.column_stack(self.point_at(np.array([s0, s1])))
        return np.concatenate([ends[:1], self.xy[i0:i1], ends[1:]])


@dataclass(frozen=True)
class RouteTrack:
    """Rows (e.g. the 10 Hz rows of a recording) placed on route paths.

    ``path_index[i]`` is the path row ``i`` is on (-1 where it is not matched) and ``s_m[i]`` its
    path coordinate (NaN where unmatched).
    """

    paths: list[RoutePath]
    path_index: np.ndarray
    s_m: np.ndarray

    def __len__(self) -> int:
        return int(self.path_index.size)

    @property
    def placed(self) -> np.ndarray:
        """Rows that lie on a path."""
        return self.path_index >= 0

    @classmethod
    def from_chains(
        cls,
        road_map: RoadMap,
        chain_edges: Sequence[np.ndarray],
        row_chain: np.ndarray,
        row_route_position_m: np.ndarray,
        *,
        extend_ahead_m: float = 320.0,
        extend_behind_m: float = 160.0,
    ) -> RouteTrack:
        """Rows on one path per matched chain: row ``i`` is on chain ``row_chain[i]`` (-1 =
        unmatched) at route coordinate ``row_route_position_m[i]`` from the start of that
        chain's first edge. This is all a later stage needs to keep from a match."""
        paths = [
            RoutePath.from_edges(
                road_map,
                np.asarray(edges, dtype=np.int64),
                extend_ahead_m=extend_ahead_m,
                extend_behind_m=extend_behind_m,
            )
            for edges in chain_edges
        ]
        chain = np.asarray(row_chain, dtype=np.int64)
        pos = np.asarray(row_route_position_m, dtype=np.float64)
        ok = (chain >= 0) & np.isfinite(pos)
        offsets = np.array([p.offset_m for p in paths] + [0.0])
        s = np.where(ok, pos + offsets[np.where(ok, chain, -1)], np.nan)
        return cls(paths=paths, path_index=np.where(ok, chain, -1), s_m=s)

    @classmethod
    def from_match(
        cls,
        result: MatchResult,
        rows: RowMatch | None = None,
        *,
        extend_ahead_m: float = 320.0,
        extend_behind_m: float = 160.0,
    ) -> RouteTrack:
        """Rows of a matcher result (``rows`` from ``interpolate``/``match_held_fixes``; without
        it, the result's own fixes) on the paths of the result's routes, one path per chain."""
        source = result if rows is None else rows
        return cls.from_chains(
            result.road_map,
            [r.edges for r in result.routes],
            source.chain,
            source.route_position_m,
            extend_ahead_m=extend_ahead_m,
            extend_behind_m=extend_behind_m,
        )

    @classmethod
    def from_route(
        cls,
        road_map: RoadMap,
        edges: np.ndarray,
        route_position_m: np.ndarray,
        *,
        extend_ahead_m: float = 320.0,
        extend_behind_m: float = 160.0,
    ) -> RouteTrack:
        """Rows on one given edge sequence at route coordinates measured from the start of
        ``edges[0]`` (NaN = unmatched row)."""
        pos = np.asarray(route_position_m, dtype=np.float64)
        return cls.from_chains(
            road_map,
            [edges],
            np.where(np.isfinite(pos), 0, -1),
            pos,
            extend_ahead_m=extend_ahead_m,
            extend_behind_m=extend_behind_m,
        )

    def rows_of(self, path: int) -> np.ndarray:
        """Row indices on one path."""
        return np.flatnonzero(self.path_index == path)

    def xy_heading(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row: position ``(x, y)`` and route heading (rad); NaN where unmatched."""
        n = len(self)
        x, y, h = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        for k, path in enumerate(self.paths):
            rows = self.rows_of(k)
            if rows.size:
                x[rows], y[rows] = path.point_at(self.s_m[rows])
                h[rows] = path.heading_at(self.s_m[rows])
        return x, y, h
