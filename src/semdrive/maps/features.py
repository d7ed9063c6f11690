"""The HERE-style semantic map features of the paper's Table I, per 10 Hz row.

Every feature is read *along the matched route* (:class:`~semdrive.maps.route.RouteTrack`): the
map knows which road the car is on and where it will go, so "the next traffic light" is the next
one on the route, not the nearest one in space. Per route path the events (intersections, lights,
crossings, yield signs, speed-limit changes) are collected once with a few vectorised passes over
the path's edges; every row is then answered with ``searchsorted`` on the event positions, so the
cost per row is constant (no per-row Python).

Units and conventions (the Drive360 column names of docs/DESIGN.md):

* Distances (``hereIntersection``, ``hereSignal``, ``herePedestrian``, ``hereYield``): metres
  along the route from the matched position to the next event at or ahead of it; NaN when the
  next one is farther than 250 m (``FeatureConfig.distance_cap_m``) or there is none.
* ``hereMmIntersection`` (our choice; the paper does not define it): the *signed* route distance
  to the nearest intersection, ahead (+) or behind (-), NaN beyond 250 m both ways. It says "just
  left a junction" (e.g. -8 m), which the ahead-only ``hereIntersection`` cannot.
* ``hereSpeedLimit``: km/h of the edge the car is on. ``hereSpeedLimit_2`` (our choice): the next
  speed limit along the route within 250 m that differs from the current one, else the current
  one (no change ahead). Edges without a known limit are skipped (the known limit carries on).
* ``hereFreeFlowSpeed``: km/h from the probe table (OSM way id -> mean speed, e.g. SUMO edge data)
  when it has the row's way, else from geometry: ``min(speed limit, sqrt(a_lat / curvature))``
  with ``a_lat = FeatureConfig.lateral_accel_mps2`` (2.0 m/s^2, a relaxed everyday value; drivers
  take bends at 1.5-3 m/s^2), capped at ``free_flow_cap_kmh`` where no limit is known.
* ``hereCurvature``: 1/m, unsigned: the mean of the Menger curvatures (inverse radius of the circle
  through the route points at ``s - w``, ``s``, ``s + w``) for ``w`` in 15, 20, 25 m. A circle of
  radius R gives exactly 1/R, a straight road 0, and OSM's vertex jitter is averaged away.
* ``hereCurrentHeading``: compass bearing of the route at the matched position, degrees clockwise
  from north in [0, 360) (the ground truth's and GPS's convention; it is the only absolute angle).
* ``here{1,5,10,20,50}mHeading``: route heading X m ahead minus the current heading, degrees in
  [-180, 180), + = left (counter-clockwise).
* Next intersection (the one ``hereIntersection`` measures to, within 250 m, else NaN):

  - ``hereSegmentEntryHeading``: heading of the route arriving at the intersection (over its last
    10 m) relative to the current heading, degrees, + = left. It is the reference of the two
    columns below, so 0 would carry no information; relative to the car it says how much the
    road bends before the junction.
  - ``hereSegmentExitHeading``: heading of the road the route takes (over its first 10 m)
    relative to the entry heading, [-180, 180), + = left: about +90 for a left turn, 0 straight.
  - ``hereSegmentOthersHeading``: the other exits' relative headings (tuple, ascending, i.e. in
    counter-clockwise order from the entry road).
  - ``hereTurnNumber``: see :func:`turn_number`.

* Exits of an intersection are the drivable roads leaving it (one-way roads pointing *into* the
  junction are not exits), except the road we came in by, whose reverse is a U-turn.
* Roundabouts (``junction=roundabout|circular`` ways, read from the OSM file): when the route
  enters or drives a ring, its next intersection's turn number counts the exits around the ring
  in driving order from there (1 = the first exit; the road we entered by comes last), so "take
  the 2nd exit" reads 2; the exit and other headings are those of the exit roads, relative to
  the entry heading. The distances still count every ring node as an intersection.
* The route ahead of the last matched fix is :class:`~semdrive.maps.route.RoutePath`'s
  straightest-continuation extension: near the end of a recording the features describe where
  the car would most likely go.
* Intersections are nodes where three or more road links of ``intersection_classes`` meet
  (service roads and driveways do not make a junction, as in the ground truth); once a node is an
  intersection, every drivable road leaving it is an exit.
* Point features count when they are on the route: on a node of a route edge (``highway=*`` node
  of the way) or, for nodes not on any drivable way, within ``near_route_m`` (3 m) of the route.
  Traffic lights and give-way/stop signs count only for the travel direction they apply to:
  ``direction``/``<kind>:direction`` = forward/backward relative to the way. Without it, one on
  a junction node or a one-way road applies; a give-way/stop sign between junctions applies to the
  direction heading towards the nearer junction (the OSM wiki's rule for signs without a
  direction); a traffic light applies both ways unless it stands within ``stop_line_m`` (30 m)
  after a junction we leave, where it is the stop line of the opposite approach (OSM maps one
  light node per approach). Crossings apply both ways. A crossing tagged
  ``crossing=traffic_signals`` also counts as a traffic light, and a traffic-light node with a
  ``crossing`` tag also as a crossing.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import shapely

from semdrive.maps.roadmap import RoadMap
from semdrive.maps.roadmap_build import DRIVABLE_HIGHWAYS
from semdrive.maps.route import (
    RoutePath,
    RouteTrack,
    arm_headings,
    compass_bearing_deg,
    wrap_deg,
)
from semdrive.osm import read_osm
from semdrive.recording.schema import HERE_COLUMNS

#: Look-ahead distances (m) of the future-heading columns ``here{X}mHeading``.
FUTURE_HEADING_M: tuple[int, ...] = (1, 5, 10, 20, 50)

#: The columns :meth:`FeatureExtractor.compute` returns: the Drive360 ``here*`` schema.
FEATURE_COLUMNS: tuple[str, ...] = HERE_COLUMNS

#: Highway classes whose junctions count as intersections (service roads are left out).
INTERSECTION_CLASSES: frozenset[str] = frozenset(DRIVABLE_HIGHWAYS) - {"service"}

_KIND_SIGNAL, _KIND_CROSSING, _KIND_YIELD = 0, 1, 2
_PASS_GAP_M = 20.0  # two projections of one off-road feature closer than this are one pass


@dataclass(frozen=True)
class FeatureConfig:
    """Parameters of the feature definitions (see the module docstring)."""

    distance_cap_m: float = 250.0
    curvature_windows_m: tuple[float, ...] = (15.0, 20.0, 25.0)
    lateral_accel_mps2: float = 2.0
    free_flow_cap_kmh: float = 130.0
    near_route_m: float = 3.0
    stop_line_m: float = 30.0
    intersection_classes: frozenset[str] = INTERSECTION_CLASSES
    signalised_crossings_are_signals: bool = True
    roundabouts: bool = True


def turn_number(exit_rel_deg: float, others_rel_deg: np.ndarray, u_turn: bool = False) -> int:
    """Index of the road taken at an intersection, counting exits counter-clockwise.

    Stand at the intersection and sweep counter-clockwise starting from the road you came in by
    (the entry road, which points back, at a relative heading of -180 degrees). Index 0 is the
    entry road itself (a U-turn); the first exit the sweep meets is 1, and so on. In relative
    headings (+ = left) the sweep meets the exits in ascending order of heading, so the rightmost
    exit is 1, straight on comes next and the leftmost exit is last::

                 2 (straight, 0 deg)
                 |
      3 (left) --+-- 1 (right, -90 deg)
       +90 deg   |
                 ^ entry (0 = back the way we came)

    This is how roundabout exits are numbered in right-hand traffic ("take the 2nd exit"), and it
    is the literal reading of Table I ("index of road at next intersection to travel
    (counter-clockwise)", range [0, inf)). The paper source's commented-out gloss "if 2, take
    the 2nd road from left" would count clockwise; we follow the table.
    """
    if u_turn:
        return 0
    return 1 + int(np.count_nonzero(np.asarray(others_rel_deg) < exit_rel_deg))


def read_roundabout_way_ids(osm_path: str | os.PathLike[str]) -> np.ndarray:
    """OSM ids of the ``junction=roundabout|circular`` ways of a file (the road map keeps no
    junction tag, and a roundabout's exits are counted around the whole ring)."""
    ids: list[int] = []
    for way in read_osm(osm_path, locations=False, ways_only=True, key_filter=("junction",)):
        if way.tags.get("junction") in ("roundabout", "circular"):
            ids.append(way.id)
    return np.unique(np.asarray(ids, dtype=np.int64))


@dataclass(frozen=True)
class _Turn:
    """The next-intersection features of one intersection passed by a path."""

    entry_heading_rad: float
    exit_rel_deg: float
    others_rel_deg: tuple[float, ...]
    turn_number: float


@dataclass
class _PathEvents:
    """Everything a path's rows need, collected once per path."""

    intersection_s: np.ndarray
    turns: list[_Turn]
    signal_s: np.ndarray
    crossing_s: np.ndarray
    yield_s: np.ndarray
    speed_kmh: np.ndarray  # per path edge, NaN where unknown
    speed_filled_kmh: np.ndarray  # per path edge, unknown limits carried on
    speed_change_s: np.ndarray  # path coordinates where the filled limit changes
    speed_change_kmh: np.ndarray  # the new limit there


@dataclass
class FeatureExtractor:
    """Computes the ``here*`` columns for rows on route paths of one road map.

    Build it once per road map (it precomputes which nodes are intersections, which point
    features apply to which driving direction, and the roundabout rings), then call
    :meth:`compute` for any number of recordings. ``free_flow_kmh_by_way`` is the probe table
    (OSM way id -> mean driving speed, km/h). ``roundabout_way_ids`` defaults to the
    ``junction=roundabout`` ways read from the road map's source file.
    """

    road_map: RoadMap
    config: FeatureConfig = field(default_factory=FeatureConfig)
    free_flow_kmh_by_way: Mapping[int, float] | None = None
    roundabout_way_ids: np.ndarray | None = None

    def __post_init__(self) -> None:
        rm = self.road_map
        cfg = self.config
        # intersections: >= 3 links of the intersection classes
        link_first = np.ones(rm.n_edges, dtype=bool)
        link_first[1:] = rm.edge_link[1:] != rm.edge_link[:-1]
        counted = link_first & np.isin(rm.edge_highway, list(cfg.intersection_classes))
        branches = np.bincount(rm.edge_u[counted], minlength=rm.n_nodes) + np.bincount(
            rm.edge_v[counted], minlength=rm.n_nodes
        )
        self.node_is_intersection: np.ndarray = branches >= 3
        # roundabout rings
        ids = self.roundabout_way_ids
        if ids is None:
            src = rm.source_path
            ids = (
                read_roundabout_way_ids(src)
                if cfg.roundabouts and src and os.path.isfile(src)
                else None
            )
        self.edge_on_ring: np.ndarray = (
            np.isin(rm.edge_way_id, np.asarray(ids, dtype=np.int64))
            if ids is not None and cfg.roundabouts
            else np.zeros(rm.n_edges, dtype=bool)
        )
        self._prepare_point_features()
        # probe table as a sorted lookup
        table = self.free_flow_kmh_by_way or {}
        keys = np.fromiter((int(k) for k in table), dtype=np.int64, count=len(table))
        vals = np.fromiter((float(v) for v in table.values()), dtype=np.float64, count=len(table))
        order = np.argsort(keys)
        self._probe_way, self._probe_kmh = keys[order], vals[order]

    # ------------------------------------------------------------------ map-level preparation
    def _kind_masks(self, f: np.ndarray) -> np.ndarray:
        """(3, n) booleans: feature rows that count as signal / crossing / yield."""
        pf = self.road_map.features
        kind, crossing = pf.kind[f], pf.crossing[f]
        signal = kind == "traffic_signals"
        if self.config.signalised_crossings_are_signals:
            signal = signal | ((kind == "crossing") & (crossing == "traffic_signals"))
        ped = (kind == "crossing") | (
            (kind == "traffic_signals") & (crossing != "") & (crossing != "no")
        )
        yld = (kind == "give_way") | (kind == "stop")
        return np.stack([signal, ped, yld])

    def _prepare_point_features(self) -> None:
        rm = self.road_map
        pf = rm.features
        f, e, off = pf.placement_feature, pf.placement_edge, pf.placement_offset_m
        direction = pf.direction[f]
        length = rm.edge_length_m[e]
        at_junction = (pf.node[f] >= 0) & self.node_is_intersection[np.maximum(pf.node[f], 0)]
        one_way = rm.edge_reverse[e] < 0
        ahead_junction = self.node_is_intersection[rm.edge_v[e]]
        behind_junction = self.node_is_intersection[rm.edge_u[e]]
        nearer_ahead = length - off <= off
        # give-way/stop without a direction: towards the nearer junction (OSM wiki)
        toward = ahead_junction & (~behind_junction | nearer_ahead)
        no_junction = ~ahead_junction & ~behind_junction
        yield_rule = at_junction | one_way | toward | no_junction
        # traffic light without a direction: ours unless it stands just past a junction we
        # leave (the stop line of the opposite approach)
        past_junction = behind_junction & (off <= self.config.stop_line_m)
        signal_rule = at_junction | one_way | ~(past_junction & ~(ahead_junction & nearer_ahead))
        fwd = rm.edge_forward[e]
        tagged = (direction == "forward") | (direction == "backward")
        tagged_ok = np.where(direction == "forward", fwd, ~fwd)
        both = np.isin(direction, ["both", "all"])
        masks = self._kind_masks(f)
        masks[_KIND_SIGNAL] &= np.where(tagged, tagged_ok, both | signal_rule)
        masks[_KIND_YIELD] &= np.where(tagged, tagged_ok, both | yield_rule)
        # CSR of placements by edge
        order = np.argsort(e, kind="stable")
        self._pl_ptr = np.searchsorted(e[order], np.arange(rm.n_edges + 1))
        self._pl_feature = f[order]
        self._pl_offset = off[order]
        self._pl_masks = masks[:, order]
        # off-road features (not on a drivable way): matched to paths by distance
        off_road = np.flatnonzero(~pf.on_road)
        self._off_xy = np.column_stack([pf.x[off_road], pf.y[off_road]])
        self._off_masks = self._kind_masks(off_road)
        self._off_tree = shapely.STRtree(shapely.points(self._off_xy)) if off_road.size else None

    # ------------------------------------------------------------------ per path
    def _path_events(self, path: RoutePath) -> _PathEvents:
        rm = self.road_map
        edges = path.edges
        # intersections at the nodes between consecutive path edges, and at the path's end
        node_s = path.edge_end_m
        is_int = self.node_is_intersection[path.edge_node_v]
        idx = np.flatnonzero(is_int)
        turns = [self._turn(path, int(k)) for k in idx]
        # point features placed on the path's edges
        lo, hi = self._pl_ptr[edges], self._pl_ptr[edges + 1]
        counts = hi - lo
        first_of = np.repeat(np.cumsum(counts) - counts, counts)
        rows = np.repeat(lo, counts) + (np.arange(int(counts.sum())) - first_of)
        pos = np.repeat(path.edge_start_m, counts) + self._pl_offset[rows]
        feat = self._pl_feature[rows]
        masks = self._pl_masks[:, rows]
        # off-road features near the path
        off_pos, off_masks = self._near_path(path)
        per_kind = []
        for kind in (_KIND_SIGNAL, _KIND_CROSSING, _KIND_YIELD):
            f_k, s_k = feat[masks[kind]], pos[masks[kind]]
            on = s_k[_passes(f_k, s_k, np.zeros(s_k.size), gap_m=0.5)]
            per_kind.append(np.unique(np.concatenate([on, off_pos[off_masks[kind]]])))
        speed = rm.edge_maxspeed_kmh[edges]
        filled = pd.Series(speed).ffill().bfill().to_numpy()
        change = np.flatnonzero(np.diff(filled) != 0) + 1 if filled.size > 1 else np.zeros(0, int)
        change = change[np.isfinite(filled[change])]
        return _PathEvents(
            intersection_s=node_s[idx],
            turns=turns,
            signal_s=per_kind[_KIND_SIGNAL],
            crossing_s=per_kind[_KIND_CROSSING],
            yield_s=per_kind[_KIND_YIELD],
            speed_kmh=speed,
            speed_filled_kmh=filled,
            speed_change_s=path.edge_start_m[change],
            speed_change_kmh=filled[change],
        )

    def _near_path(self, path: RoutePath) -> tuple[np.ndarray, np.ndarray]:
        """Path coordinates of the off-road point features within ``near_route_m`` of the path,
        one per pass (the closest approach), and their (3, n) kind masks."""
        near = self.config.near_route_m
        empty = (np.zeros(0), np.zeros((3, 0), dtype=bool))
        if self._off_tree is None:
            return empty
        segments = shapely.linestrings(np.stack([path.xy[:-1], path.xy[1:]], axis=1))
        si, fi = self._off_tree.query(segments, predicate="dwithin", distance=near)
        if fi.size == 0:
            return empty
        p = self._off_xy[fi]
        a = path.xy[si]
        d = path.xy[si + 1] - a
        seg_len = path.s_m[si + 1] - path.s_m[si]
        t = np.clip(((p - a) * d).sum(axis=1) / np.maximum(seg_len**2, 1e-12), 0.0, 1.0)
        dist = np.hypot(*(a + t[:, None] * d - p).T)
        s = path.s_m[si] + t * seg_len
        keep = _passes(fi, s, dist, gap_m=_PASS_GAP_M)
        return s[keep], self._off_masks[:, fi[keep]]

    def _turn(self, path: RoutePath, k: int) -> _Turn:
        """Next-intersection features at the node ending path edge ``k``."""
        rm = self.road_map
        entry = int(path.edges[k])
        node = int(rm.edge_v[entry])
        h_in = float(arm_headings(rm, [entry], at_start=False)[0])
        nan = _Turn(h_in, math.nan, (), math.nan)
        if k + 1 >= path.edges.size:
            return nan  # the path ends here: the road taken is unknown
        taken = int(path.edges[k + 1])
        ring = self.edge_on_ring
        if ring[taken] or ring[entry]:
            return self._roundabout_turn(path, k, h_in)
        outs = rm.out_edges(node)
        u_turn_edge = int(rm.edge_reverse[entry])
        exits = outs[outs != u_turn_edge]
        rel = (
            wrap_deg(np.degrees(arm_headings(rm, exits, at_start=True) - h_in))
            if exits.size
            else np.zeros(0)
        )
        if taken == u_turn_edge:
            ours = float(wrap_deg(np.degrees(arm_headings(rm, [taken], at_start=True)[0] - h_in)))
            return _Turn(h_in, ours, tuple(np.sort(rel).tolist()), 0.0)
        mine = exits == taken
        if not mine.any():  # not a continuous path through the node: nothing to say
            return _Turn(h_in, math.nan, tuple(np.sort(rel).tolist()), math.nan)
        ours = float(rel[mine][0])
        others = np.sort(rel[~mine])
        return _Turn(h_in, ours, tuple(others.tolist()), float(turn_number(ours, others)))

    def _roundabout_turn(self, path: RoutePath, k: int, h_in: float) -> _Turn:
        """Exits of a roundabout counted around the ring from the node ending path edge ``k``.

        Walking the ring in its driving direction from that node, every road leaving the ring is
        an exit, in the order met (1 = the first); the road we entered by comes last (a full
        circle). Headings are relative to the entry heading at the node, as elsewhere.
        """
        rm = self.road_map
        ring = self.edge_on_ring
        entry = int(path.edges[k])
        start = int(rm.edge_v[entry])
        on_ring = bool(ring[entry])
        exits: list[int] = []

        def exits_at(node: int, heading_rad: float) -> list[int]:
            outs = rm.out_edges(node)
            outs = outs[~ring[outs]]
            if outs.size > 1:  # several roads leave one ring node: counter-clockwise order
                rel = wrap_deg(np.degrees(arm_headings(rm, outs, at_start=True) - heading_rad))
                outs = outs[np.argsort(rel)]
            return [int(o) for o in outs]

        cur_node, cur_heading = start, h_in
        if on_ring:
            exits += exits_at(start, h_in)
        for _ in range(200):
            ring_out = rm.out_edges(cur_node)
            ring_out = ring_out[ring[ring_out]]
            if ring_out.size == 0:
                break
            rel = np.abs(
                wrap_deg(np.degrees(arm_headings(rm, ring_out, at_start=True) - cur_heading))
            )
            step = int(ring_out[np.argmin(rel)])
            cur_node = int(rm.edge_v[step])
            cur_heading = float(arm_headings(rm, [step], at_start=False)[0])
            if cur_node == start:
                if not on_ring:
                    exits += exits_at(start, cur_heading)
                break
            exits += exits_at(cur_node, cur_heading)
        later = path.edges[k + 1 :]
        leave = np.flatnonzero(~ring[later])
        taken = int(later[leave[0]]) if leave.size else -1
        ex = np.asarray(exits, dtype=np.int64)
        rel_all = (
            wrap_deg(np.degrees(arm_headings(rm, ex, at_start=True) - h_in))
            if ex.size
            else np.zeros(0)
        )
        if taken < 0 or taken not in exits:
            return _Turn(h_in, math.nan, tuple(np.sort(rel_all).tolist()), math.nan)
        i = exits.index(taken)
        others = np.sort(np.delete(rel_all, i))
        return _Turn(h_in, float(rel_all[i]), tuple(others.tolist()), float(i + 1))

    # ------------------------------------------------------------------ per row
    def compute(self, track: RouteTrack) -> pd.DataFrame:
        """The ``here*`` columns (:data:`FEATURE_COLUMNS`) for every row of a track; NaN (and an
        empty heading list) on rows that are not on a path."""
        n = len(track)
        out: dict[str, np.ndarray] = {c: np.full(n, np.nan) for c in FEATURE_COLUMNS}
        others = np.empty(n, dtype=object)
        others[:] = [()] * n
        for k, path in enumerate(track.paths):
            rows = track.rows_of(k)
            if rows.size == 0:
                continue
            cols, oth = self._rows_on_path(path, track.s_m[rows])
            for c, v in cols.items():
                out[c][rows] = v
            others[rows] = oth
        frame = pd.DataFrame(
            {c: out[c] for c in FEATURE_COLUMNS if c != "hereSegmentOthersHeading"}
        )
        frame.insert(
            FEATURE_COLUMNS.index("hereSegmentOthersHeading"), "hereSegmentOthersHeading", others
        )
        return frame

    def _rows_on_path(
        self, path: RoutePath, s: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        rm = self.road_map
        cfg = self.config
        cap = cfg.distance_cap_m
        ev = self._path_events(path)
        cols: dict[str, np.ndarray] = {}
        x, y = path.point_at(s)
        cols["hereMmLatitude"], cols["hereMmLongitude"] = rm.to_latlon(x, y)
        # distances
        cols["hereIntersection"], nxt = _distance_ahead(ev.intersection_s, s, cap)
        cols["hereSignal"], _ = _distance_ahead(ev.signal_s, s, cap)
        cols["herePedestrian"], _ = _distance_ahead(ev.crossing_s, s, cap)
        cols["hereYield"], _ = _distance_ahead(ev.yield_s, s, cap)
        cols["hereMmIntersection"] = _signed_nearest(ev.intersection_s, s, cap)
        # speeds
        k = path.edge_index_at(s)
        limit = ev.speed_kmh[k]
        cols["hereSpeedLimit"] = limit
        j = np.searchsorted(ev.speed_change_s, s, side="right")
        has = j < ev.speed_change_s.size
        jc = np.minimum(j, max(ev.speed_change_s.size - 1, 0))
        change_ahead = has & (ev.speed_change_s[jc] - s <= cap) if ev.speed_change_s.size else has
        cols["hereSpeedLimit_2"] = np.where(
            change_ahead,
            ev.speed_change_kmh[jc] if ev.speed_change_s.size else np.nan,
            ev.speed_filled_kmh[k],
        )
        curvature = self._curvature(path, s)
        cols["hereCurvature"] = curvature
        with np.errstate(divide="ignore", invalid="ignore"):
            v_curve = np.sqrt(cfg.lateral_accel_mps2 / curvature) * 3.6
        geometric = np.fmin(np.where(np.isfinite(limit), limit, cfg.free_flow_cap_kmh), v_curve)
        free = geometric
        if self._probe_way.size:
            way = rm.edge_way_id[path.edges[k]]
            p = np.minimum(np.searchsorted(self._probe_way, way), self._probe_way.size - 1)
            hit = self._probe_way[p] == way
            free = np.where(hit & np.isfinite(self._probe_kmh[p]), self._probe_kmh[p], geometric)
        cols["hereFreeFlowSpeed"] = free
        # headings
        h0 = path.heading_at(s)
        cols["hereCurrentHeading"] = compass_bearing_deg(h0)
        for d in FUTURE_HEADING_M:
            cols[f"here{d}mHeading"] = wrap_deg(np.degrees(path.heading_at(s + d) - h0))
        # next intersection
        found = np.isfinite(cols["hereIntersection"])
        ti = np.where(found, nxt, 0)
        if ev.turns:
            entry = np.array([t.entry_heading_rad for t in ev.turns])[ti]
            exit_rel = np.array([t.exit_rel_deg for t in ev.turns])[ti]
            number = np.array([t.turn_number for t in ev.turns])[ti]
            oth_list = [t.others_rel_deg for t in ev.turns]
        else:
            entry = exit_rel = number = np.full(s.size, np.nan)
            oth_list = [()]
        cols["hereSegmentEntryHeading"] = np.where(found, wrap_deg(np.degrees(entry - h0)), np.nan)
        cols["hereSegmentExitHeading"] = np.where(found, exit_rel, np.nan)
        cols["hereTurnNumber"] = np.where(found, number, np.nan)
        others = np.empty(s.size, dtype=object)
        others[:] = [
            oth_list[i] if f else () for i, f in zip(ti.tolist(), found.tolist(), strict=True)
        ]
        return cols, others

    def _curvature(self, path: RoutePath, s: np.ndarray) -> np.ndarray:
        """Mean Menger curvature (1/m) over the configured half-windows (see module doc)."""
        x1, y1 = path.point_at(s)
        acc = np.zeros(s.size)
        cnt = np.zeros(s.size)
        for w in self.config.curvature_windows_m:
            x0, y0 = path.point_at(np.clip(s - w, 0.0, path.length_m))
            x2, y2 = path.point_at(np.clip(s + w, 0.0, path.length_m))
            a = np.hypot(x1 - x0, y1 - y0)
            b = np.hypot(x2 - x1, y2 - y1)
            c = np.hypot(x2 - x0, y2 - y0)
            cross = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
            ok = (a > 1.0) & (b > 1.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                k = np.where(ok, 2.0 * np.abs(cross) / (a * b * c), 0.0)
            acc += np.where(ok, k, 0.0)
            cnt += ok
        with np.errstate(invalid="ignore"):
            return np.where((cnt > 0) & np.isfinite(s), acc / np.maximum(cnt, 1), np.nan)


def _passes(feature: np.ndarray, s: np.ndarray, priority: np.ndarray, gap_m: float) -> np.ndarray:
    """Indices keeping one entry per feature and pass: entries of one feature closer than
    ``gap_m`` along the path are one pass, of which the lowest ``priority`` is kept. (A feature
    on a graph node is placed on both edges meeting there; an off-road one projects onto several
    segments; a route through a loop passes a feature twice.)"""
    if s.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort((s, feature))
    f, p = feature[order], s[order]
    new = np.ones(f.size, dtype=bool)
    new[1:] = (f[1:] != f[:-1]) | (p[1:] - p[:-1] > gap_m)
    group = np.cumsum(new)
    best = np.lexsort((priority[order], group))
    first = np.ones(best.size, dtype=bool)
    first[1:] = group[best][1:] != group[best][:-1]
    return order[best[first]]


def _distance_ahead(
    events_s: np.ndarray, s: np.ndarray, cap_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the next event at or ahead of each position (NaN beyond ``cap_m``) and its
    index into ``events_s``."""
    j = np.searchsorted(events_s, s - 1e-9, side="left")
    if events_s.size == 0:
        return np.full(s.size, np.nan), j
    jc = np.minimum(j, events_s.size - 1)
    d = events_s[jc] - s
    ok = (j < events_s.size) & (d <= cap_m)
    return np.where(ok, np.maximum(d, 0.0), np.nan), jc


def _signed_nearest(events_s: np.ndarray, s: np.ndarray, cap_m: float) -> np.ndarray:
    """Signed distance to the nearest event, + ahead, - behind; NaN beyond ``cap_m``."""
    if events_s.size == 0:
        return np.full(s.size, np.nan)
    ahead, _ = _distance_ahead(events_s, s, math.inf)
    j = np.searchsorted(events_s, s - 1e-9, side="left") - 1
    behind = np.where(j >= 0, events_s[np.maximum(j, 0)] - s, np.nan)
    best = np.where(np.fmin(ahead, np.inf) <= np.fmin(-behind, np.inf), ahead, behind)
    best = np.where(np.isnan(ahead), behind, np.where(np.isnan(behind), ahead, best))
    return np.where(np.abs(best) <= cap_m, best, np.nan)


def compute_features(
    road_map: RoadMap,
    track: RouteTrack,
    free_flow_kmh_by_way: Mapping[int, float] | None = None,
    config: FeatureConfig | None = None,
) -> pd.DataFrame:
    """One-shot :class:`FeatureExtractor` (build the extractor yourself to reuse it)."""
    extractor = FeatureExtractor(road_map, config or FeatureConfig(), free_flow_kmh_by_way)
    return extractor.compute(track)


def format_heading_list(values: tuple[float, ...] | list[float]) -> str:
    """``hereSegmentOthersHeading`` cell text: "[-90.0, 12.5]" (read back by the reader)."""
    return "[" + ", ".join(f"{v:.1f}" for v in values) + "]"
