"""HMM map matching of GPS traces onto a :class:`~semdrive.maps.roadmap.RoadMap`.

The model is Newson & Krumm (2009), "Hidden Markov map matching through noise and sparseness":

* **States** of an observation are its candidate positions: the projection onto each directed
  edge within ``radius_m`` (the ``max_candidates`` nearest).
* **Emission**: Gaussian on the observation-to-road distance, ``sigma_z_m`` (4.07 m by default,
  their estimate and Valhalla Meili's default).
* **Transition**: exponential on ``|route distance - straight-line distance|`` between consecutive
  observations with scale ``beta_m`` (3 m, Meili's default). Route distances respect edge
  direction: going back along a one-way more than ``reverse_tolerance_m`` needs a real detour, so
  a wrong-direction candidate is costly. Backward jitter within the tolerance (on one edge, or
  onto the edge just before across a node) is a *negative* route distance: standing still stays
  cheap, wrong-way driving does not. Turning onto the reverse edge costs ``uturn_penalty``
  except at a dead end.
* **Route distances** come from an upper-bounded origin-destination table (:class:`Ubodt`, the
  idea of FMM, Yang & Gidofalvi 2018): bounded Dijkstra from every node once, stored in an
  open-addressing hash table that is probed for all candidate pairs of a trace at once (numpy,
  no per-pair Python). Steps whose plausible route is longer than the table's bound (time gaps)
  fall back to a bounded Dijkstra from just their source nodes.
* **Viterbi** decoding with two robustness additions: an observation may be *skipped* as an
  outlier (up to ``max_skip`` in a row, ``outlier_penalty`` nats each; its position is then
  interpolated along the route), and the chain may *break* and restart (``break_penalty`` nats),
  the only way on where no transition is possible (disconnected roads, gaps over ``max_gap_s``).

Two additions deal with a standing car, whose jitter a forward-only HMM would otherwise turn into
creeping, U-turns or a hop past the junction it waits at: consecutive fixes of a standing car
(from a caller's ``stationary`` mask, e.g. CAN speed, or a GPS-only detector) are merged into one
observation at their trimmed mean, with a sharper emission; and after decoding, the positions
along the chosen route are smoothed in time (a penalised least-squares track, then made
monotone). The route itself is rebuilt from the states, following the furthest point reached and
dropping an edge the head overshot onto when the car then went another way.

Costs are negative log-likelihoods (nats). All positions are in the road map's metric frame.

Use :class:`MapMatcher` (``match`` for fixes, ``match_held_fixes`` for 10 Hz rows that hold the
last 1 Hz fix), or :func:`semdrive.maps.trace_csv.match_csv` for the ``semdrive match`` CSV
contract.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np
from scipy.linalg import solveh_banded
from scipy.optimize import isotonic_regression
from scipy.sparse.csgraph import dijkstra

from semdrive.maps.roadmap import EdgeCandidates, RoadMap

_EMPTY_KEY = np.int64(-1)
_HASH_MULT_INT = 0x9E3779B97F4A7C15
_HASH_MULT = np.uint64(_HASH_MULT_INT)
_MASK64 = (1 << 64) - 1


class MatchStatus(IntEnum):
    """What the matcher made of one input fix or row."""

    MATCHED = 0  # decoded by Viterbi onto one of its (or its standing group's) candidates
    INTERPOLATED = 1  # inside a matched chain, but skipped as an outlier or without candidates:
    #                   its position is interpolated along the route by time
    UNMATCHED = 2  # outside every chain (off the map, or an isolated fix with no usable route)
    INVALID = 3  # NaN/inf time or coordinates, or a time not after the previous valid time


@dataclass(frozen=True)
class MatcherConfig:
    """Parameters of the HMM. Distances in metres, times in seconds, penalties in nats."""

    sigma_z_m: float = 4.07  # GPS noise std of the emission (Newson & Krumm)
    beta_m: float = 3.0  # scale of the exponential transition (Valhalla Meili default)
    radius_m: float = 50.0  # candidate search radius
    max_candidates: int = 8  # nearest directed edges kept per fix
    max_speed_mps: float = 50.0  # route per step is at most max_speed * dt + route_slack_m ...
    route_factor: float = 5.0  # ... and at most route_factor * straight distance + route_slack_m
    route_slack_m: float = 50.0
    reverse_tolerance_m: float = 5.0  # backward jitter along an edge treated as standing still
    max_skip: int = 1  # consecutive fixes that may be skipped as outliers (0 = none)
    outlier_penalty: float = 8.0  # cost of skipping a fix (a 4-sigma emission)
    break_penalty: float = 150.0  # cost of restarting the chain (a 450 m route mismatch)
    uturn_penalty: float = 10.0  # extra cost of turning back onto the reverse of an edge
    # merge fixes of a standing car: detector radius (m); None = stationary_noise_factor x the
    # trace's estimated noise (Newson & Krumm's 1.4826 x median distance to the nearest road)
    stationary_radius_m: float | None = None  # 0 = never merge
    stationary_noise_factor: float = 3.0
    stationary_window_s: float = 3.0  # time averaged on each side by the standing-car detector
    standing_gain: float = 2.0  # a standing group's emission: sigma / min(sqrt(n), standing_gain)
    max_gap_s: float = 60.0  # no transition across a longer time gap: the chain restarts
    # bound of the precomputed shortest paths: covers every step up to ~9 s at max_speed; longer
    # steps use Dijkstra. Memory is ~32 bytes x nodes x nodes reachable within the bound.
    ubodt_delta_m: float = 500.0
    smoothing_q: float = 1.0  # acceleration noise (m^2/s^3) of the along-route smoother (0 = off)
    hold_s: float = 1.0  # rows up to this long after a chain's last fix keep its last position

    def __post_init__(self) -> None:
        for name in ("sigma_z_m", "beta_m", "radius_m", "max_speed_mps", "ubodt_delta_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MatcherConfig.{name} must be positive")
        if self.max_candidates < 1 or self.max_skip < 0:
            raise ValueError("MatcherConfig needs max_candidates >= 1 and max_skip >= 0")


# ---------------------------------------------------------------------- shortest-path table
class Ubodt:
    """Upper-bounded origin-destination table: every node pair whose shortest path is <= delta.

    Built once per road map by bounded Dijkstra from every node (scipy, in chunks). Entries live in
    an open-addressing hash table keyed by ``src * n_nodes + dst`` holding the distance (m) and the
    predecessor of ``dst`` on the path (to rebuild routes). Lookups are vectorised.
    """

    def __init__(self, road_map: RoadMap, delta_m: float) -> None:
        self.n_nodes = road_map.n_nodes
        self.delta_m = float(delta_m)
        graph = road_map.graph
        # scipy returns dense (sources x nodes) rows: about 16 MB of them at a time
        chunk_nodes = max(1, min(512, 1_000_000 // max(self.n_nodes, 1)))
        keys_l, dist_l, pred_l = [], [], []
        for lo in range(0, self.n_nodes, chunk_nodes):
            src = np.arange(lo, min(lo + chunk_nodes, self.n_nodes))
            d, p = dijkstra(
                graph, directed=True, indices=src, limit=self.delta_m, return_predecessors=True
            )
            r, c = np.nonzero(np.isfinite(d))
            keys_l.append(src[r].astype(np.int64) * self.n_nodes + c)
            dist_l.append(d[r, c].astype(np.float32))
            pred_l.append(p[r, c].astype(np.int32))
        keys = np.concatenate(keys_l)
        self.n_entries = int(keys.size)
        bits = max(4, math.ceil(math.log2(max(2 * keys.size, 16))))
        self._bits = np.uint64(64 - bits)
        self._mask = (1 << bits) - 1
        self._keys = np.full(1 << bits, _EMPTY_KEY, dtype=np.int64)
        self._dist = np.zeros(1 << bits, dtype=np.float32)
        self._pred = np.zeros(1 << bits, dtype=np.int32)
        self._insert(keys, np.concatenate(dist_l), np.concatenate(pred_l))

    @property
    def nbytes(self) -> int:
        return int(self._keys.nbytes + self._dist.nbytes + self._pred.nbytes)

    def _hash(self, keys: np.ndarray) -> np.ndarray:
        return ((keys.astype(np.uint64) * _HASH_MULT) >> self._bits).astype(np.int64)

    def _insert(self, keys: np.ndarray, dist: np.ndarray, pred: np.ndarray) -> None:
        slot = self._hash(keys)
        pending = np.arange(keys.size)
        while pending.size:
            s = slot[pending]
            empty = self._keys[s] == _EMPTY_KEY
            cand, cs = pending[empty], s[empty]
            _, first = np.unique(cs, return_index=True)
            win = cand[first]
            self._keys[cs[first]] = keys[win]
            self._dist[cs[first]] = dist[win]
            self._pred[cs[first]] = pred[win]
            won = np.zeros(keys.size, dtype=bool)
            won[win] = True
            pending = pending[~won[pending]]
            slot[pending] = (slot[pending] + 1) & self._mask

    def _find(self, keys: np.ndarray) -> np.ndarray:
        """Slot of each key, -1 where absent."""
        slot = self._hash(keys)
        res = np.full(keys.size, -1, dtype=np.int64)
        active = np.arange(keys.size)
        while active.size:
            s = slot[active]
            k = self._keys[s]
            hit = k == keys[active]
            res[active[hit]] = s[hit]
            go_on = ~hit & (k != _EMPTY_KEY)
            active = active[go_on]
            slot[active] = (s[go_on] + 1) & self._mask
        return res

    def lookup_one(self, src: int, dst: int) -> tuple[float, int]:
        """Scalar :meth:`lookup` in plain Python (for route rebuilding, one pair at a time)."""
        key = src * self.n_nodes + dst
        slot = ((key * _HASH_MULT_INT) & _MASK64) >> int(self._bits)
        keys = self._keys
        while True:
            k = int(keys[slot])
            if k == key:
                return float(self._dist[slot]), int(self._pred[slot])
            if k == -1:
                return math.inf, -1
            slot = (slot + 1) & self._mask

    def lookup(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shortest distance (m, inf beyond delta) and predecessor of ``dst`` (-1 if none)."""
        src = np.asarray(src, dtype=np.int64)
        dst = np.asarray(dst, dtype=np.int64)
        slot = self._find(src * self.n_nodes + dst)
        hit = slot >= 0
        dist = np.full(src.shape, np.inf)
        pred = np.full(src.shape, -1, dtype=np.int64)
        dist[hit] = self._dist[slot[hit]]
        pred[hit] = self._pred[slot[hit]]
        return dist, pred


# ---------------------------------------------------------------------- results
@dataclass(frozen=True)
class Route:
    """The edge sequence one matched chain drove, with its time-position anchors.

    Route coordinate ``p`` (m) is the distance along the route from the start of ``edges[0]``;
    edge ``edges[k]`` spans ``[edge_start_m[k], edge_start_m[k] + length)``. The anchors are the
    chain's decoded observations (a standing group anchors its first and last time) after
    smoothing: ``anchor_time_s`` increasing, ``anchor_position_m`` non-decreasing, so position
    along the route is a monotone, piecewise-linear function of time.
    """

    edges: np.ndarray  # int64 directed edges in driving order (an edge may recur after a loop)
    edge_start_m: np.ndarray  # float64 route coordinate of the start of each edge
    length_m: float  # route coordinate of the end of the last edge
    anchor_time_s: np.ndarray
    anchor_position_m: np.ndarray

    @property
    def start_time_s(self) -> float:
        return float(self.anchor_time_s[0])

    @property
    def end_time_s(self) -> float:
        return float(self.anchor_time_s[-1])

    def position_at(self, time_s: np.ndarray, hold_s: float = 0.0) -> np.ndarray:
        """Route coordinate at each time by linear interpolation; NaN outside the chain's span
        (times up to ``hold_s`` after the last anchor keep the last position)."""
        t = np.asarray(time_s, dtype=np.float64)
        p = np.interp(t, self.anchor_time_s, self.anchor_position_m)
        inside = (t >= self.anchor_time_s[0]) & (t <= self.anchor_time_s[-1] + hold_s)
        return np.where(inside, p, np.nan)

    def locate(self, position_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Route coordinate -> (index into ``edges``, edge, offset along the edge, m)."""
        p = np.clip(np.asarray(position_m, dtype=np.float64), 0.0, self.length_m)
        k = np.clip(np.searchsorted(self.edge_start_m, p, side="right") - 1, 0, self.edges.size - 1)
        return k, self.edges[k], p - self.edge_start_m[k]


@dataclass(frozen=True)
class MatchResult:
    """Per input fix (arrays of the input's length) plus one :class:`Route` per chain.

    ``status`` is a :class:`MatchStatus`. Where a fix has a position (MATCHED or INTERPOLATED) it
    is the route's smoothed position at the fix's time: ``matched_x``/``matched_y`` (map metres),
    ``matched_lat``/``matched_lon``, ``edge`` (directed edge), ``osm_way_id``, ``offset_m`` (along
    the edge), ``heading_rad`` (of the road there, in the driving direction, radians CCW from
    east), ``distance_m`` (raw fix to matched position), ``chain`` (index into ``routes``) and
    ``route_position_m`` (route coordinate in that chain). Elsewhere they are NaN / -1.
    ``x``/``y`` are the input fixes in map metres. ``break_before`` marks the first fix of every
    chain after the first (the HMM restarted there); ``outlier`` marks fixes the HMM skipped;
    ``standing`` marks fixes merged into one observation because the car stood still.
    """

    road_map: RoadMap = field(repr=False)
    config: MatcherConfig = field(repr=False)
    time_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    x: np.ndarray
    y: np.ndarray
    status: np.ndarray
    matched_x: np.ndarray
    matched_y: np.ndarray
    matched_lat: np.ndarray
    matched_lon: np.ndarray
    edge: np.ndarray
    osm_way_id: np.ndarray
    offset_m: np.ndarray
    heading_rad: np.ndarray
    distance_m: np.ndarray
    chain: np.ndarray
    route_position_m: np.ndarray
    break_before: np.ndarray
    outlier: np.ndarray
    standing: np.ndarray
    routes: list[Route]

    def __len__(self) -> int:
        return int(self.time_s.size)

    @property
    def matched(self) -> np.ndarray:
        """Fixes that Viterbi decoded (status MATCHED)."""
        return self.status == MatchStatus.MATCHED

    @property
    def route_edges(self) -> np.ndarray:
        """All chains' edge sequences, concatenated in time order."""
        if not self.routes:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate([r.edges for r in self.routes])

    def interpolate(self, time_s: np.ndarray, hold_s: float | None = None) -> RowMatch:
        """Positions on the matched route at arbitrary times (e.g. every 10 Hz row).

        A time inside a chain's span is placed by linear interpolation of the route coordinate
        between the chain's matched fixes; up to ``hold_s`` (default ``config.hold_s``) after a
        chain's last fix the last position is kept. Its status is MATCHED if the last fix at or
        before it is MATCHED, else INTERPOLATED; times outside every chain are UNMATCHED, and NaN
        or non-increasing times (relative to the previous rows) INVALID.
        """
        hold = self.config.hold_s if hold_s is None else float(hold_s)
        t = np.asarray(time_s, dtype=np.float64)
        n = t.size
        status = np.full(n, MatchStatus.UNMATCHED, dtype=np.int8)
        status[~_increasing_mask(t)] = MatchStatus.INVALID
        chain = np.full(n, -1, dtype=np.int64)
        pos = np.full(n, np.nan)
        for c, route in enumerate(self.routes):
            todo = (chain < 0) & (status != MatchStatus.INVALID)
            p = route.position_at(t[todo], hold)
            got = np.isfinite(p)
            idx = np.flatnonzero(todo)[got]
            chain[idx] = c
            pos[idx] = p[got]
        have = chain >= 0
        edge = np.full(n, -1, dtype=np.int64)
        offset = np.full(n, np.nan)
        mx = np.full(n, np.nan)
        my = np.full(n, np.nan)
        heading = np.full(n, np.nan)
        for c, route in enumerate(self.routes):
            sel = np.flatnonzero(chain == c)
            if sel.size:
                _, e, off = route.locate(pos[sel])
                edge[sel] = e
                offset[sel] = off
        if have.any():
            hx, hy, hh = self.road_map.point_at(edge[have], offset[have])
            mx[have], my[have], heading[have] = hx, hy, hh
        lat, lon = self.road_map.to_latlon(mx, my)
        # status from the last valid fix at or before each time
        fix_ok = self.status != MatchStatus.INVALID
        fix_t = self.time_s[fix_ok]
        fix_matched = self.status[fix_ok] == MatchStatus.MATCHED
        if fix_t.size:
            k = np.searchsorted(fix_t, t, side="right") - 1
            own = fix_matched[np.clip(k, 0, None)] & (k >= 0)
        else:
            own = np.zeros(n, dtype=bool)
        status[have] = np.where(own[have], MatchStatus.MATCHED, MatchStatus.INTERPOLATED)
        way = np.where(have, self.road_map.edge_way_id[np.maximum(edge, 0)], -1)
        return RowMatch(
            time_s=t,
            status=status,
            matched_x=mx,
            matched_y=my,
            matched_lat=lat,
            matched_lon=lon,
            edge=edge,
            osm_way_id=way,
            offset_m=offset,
            heading_rad=heading,
            chain=chain,
            route_position_m=pos,
        )


@dataclass(frozen=True)
class RowMatch:
    """Matched positions at arbitrary times (see :meth:`MatchResult.interpolate`); same field
    meanings as :class:`MatchResult`, ``chain`` indexing the same ``routes``."""

    time_s: np.ndarray
    status: np.ndarray
    matched_x: np.ndarray
    matched_y: np.ndarray
    matched_lat: np.ndarray
    matched_lon: np.ndarray
    edge: np.ndarray
    osm_way_id: np.ndarray
    offset_m: np.ndarray
    heading_rad: np.ndarray
    chain: np.ndarray
    route_position_m: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.size)

    def without_own_fix(self, no_fix: np.ndarray) -> RowMatch:
        """The same rows, where rows flagged in ``no_fix`` (no usable GPS of their own) are never
        MATCHED: placed along the route they are INTERPOLATED, else INVALID."""
        status = self.status.copy()
        placed = self.chain >= 0
        status[no_fix & placed] = MatchStatus.INTERPOLATED
        status[no_fix & ~placed] = MatchStatus.INVALID
        return replace(self, status=status)

    def status_counts(self) -> dict[str, int]:
        """Rows per status, by lower-case name (``matched``, ``interpolated``, ...)."""
        counts = np.bincount(self.status.astype(np.int64), minlength=len(MatchStatus))
        return {s.name.lower(): int(counts[s]) for s in MatchStatus}


def _increasing_mask(t: np.ndarray) -> np.ndarray:
    """Finite times strictly after every earlier finite time."""
    finite = np.isfinite(t)
    if t.size == 0:
        return finite
    running = np.maximum.accumulate(np.where(finite, t, -np.inf))
    prev = np.concatenate([[-np.inf], running[:-1]])
    return finite & (t > prev)


# ---------------------------------------------------------------------- the matcher
class MapMatcher:
    """Newson & Krumm HMM map matcher over one road map.

    Construction builds the shortest-path table (:class:`Ubodt`) once; ``match`` is then cheap and
    can be called for any number of traces. Pass a prebuilt ``ubodt`` to share it between matchers.
    """

    def __init__(
        self,
        road_map: RoadMap,
        config: MatcherConfig | None = None,
        ubodt: Ubodt | None = None,
    ) -> None:
        self.road_map = road_map
        self.config = config or MatcherConfig()
        if ubodt is None:
            ubodt = Ubodt(road_map, self.config.ubodt_delta_m)
        self.ubodt = ubodt
        self._len = road_map.edge_length_m
        self._u = road_map.edge_u
        self._v = road_map.edge_v
        self._rev = road_map.edge_reverse
        self._dead_end = road_map.node_branch_count <= 1
        # (u, v) -> shortest edge between them, for rebuilding routes without numpy overhead
        best = road_map.edge_between(road_map.edge_u, road_map.edge_v)
        self._pair_edge = {
            (int(a), int(b)): int(e)
            for a, b, e in zip(road_map.edge_u, road_map.edge_v, best, strict=True)
        }

    # ------------------------------------------------------------------ public entry points
    def match(
        self,
        time_s: np.ndarray,
        lat: np.ndarray,
        lon: np.ndarray,
        stationary: np.ndarray | None = None,
    ) -> MatchResult:
        """Match GPS fixes (WGS84 degrees, seconds since any epoch) in the given order.

        ``stationary`` (one bool per fix, e.g. from CAN speed < 0.5 m/s) says where the car
        stood still; a detector on the GPS (``stationary_radius_m``) adds what it finds.
        Consecutive standing fixes are matched as one observation.
        """
        lat = np.asarray(lat, dtype=np.float64).ravel()
        lon = np.asarray(lon, dtype=np.float64).ravel()
        time_s = np.asarray(time_s, dtype=np.float64).ravel()
        if not (lat.size == lon.size == time_s.size):
            raise ValueError(
                "time, lat and lon must have one length "
                f"(got {time_s.size}, {lat.size}, {lon.size})"
            )
        x, y = self.road_map.to_xy(lat, lon)
        return self._match(time_s, x.ravel(), y.ravel(), lat, lon, stationary)

    def match_xy(
        self,
        time_s: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        stationary: np.ndarray | None = None,
    ) -> MatchResult:
        """Match fixes already in the road map's metric frame (see :meth:`match`)."""
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        time_s = np.asarray(time_s, dtype=np.float64).ravel()
        if not (x.size == y.size == time_s.size):
            raise ValueError("time, x and y must have one length")
        lat, lon = self.road_map.to_latlon(x, y)
        return self._match(time_s, x, y, lat, lon, stationary)

    def match_held_fixes(
        self,
        time_s: np.ndarray,
        lat: np.ndarray,
        lon: np.ndarray,
        stationary: np.ndarray | None = None,
    ) -> tuple[MatchResult, RowMatch]:
        """Match rows that hold the last GPS fix between updates (e.g. 10 Hz rows, 1 Hz GPS).

        A new fix starts wherever ``(lat, lon)`` differs from the previous row; each fix gets the
        time of its first row (and that row's ``stationary`` flag, if given). The distinct fixes
        are matched, then every row is interpolated by its own time. Returns the per-fix result
        and the per-row match.
        """
        time_s = np.asarray(time_s, dtype=np.float64).ravel()
        lat = np.asarray(lat, dtype=np.float64).ravel()
        lon = np.asarray(lon, dtype=np.float64).ravel()
        fix = distinct_fix_rows(lat, lon)
        if fix.size == 0:
            raise ValueError(
                f"no usable GPS fix in {time_s.size} rows (every fix NaN or not a number)"
            )
        st = None if stationary is None else np.asarray(stationary, dtype=bool).ravel()[fix]
        result = self.match(time_s[fix], lat[fix], lon[fix], st)
        rows = result.interpolate(time_s)
        return result, rows.without_own_fix(~(np.isfinite(lat) & np.isfinite(lon)))

    # ------------------------------------------------------------------ internals
    def _match(
        self,
        t: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        lat: np.ndarray,
        lon: np.ndarray,
        stationary: np.ndarray | None,
    ) -> MatchResult:
        cfg = self.config
        n = t.size
        status = np.full(n, MatchStatus.UNMATCHED, dtype=np.int8)
        valid = _increasing_mask(t) & np.isfinite(x) & np.isfinite(y)
        status[~valid] = MatchStatus.INVALID  # left out; it cannot disturb the others
        vidx = np.flatnonzero(valid)
        vx, vy, vt = x[vidx], y[vidx], t[vidx]
        fix_cand = self.road_map.query_edges(vx, vy, cfg.radius_m, cfg.max_candidates)
        radius = cfg.stationary_radius_m
        if radius is None:
            radius = cfg.stationary_noise_factor * _noise_estimate(
                fix_cand, vidx.size, cfg.sigma_z_m
            )
        dt = np.diff(vt)
        period = float(np.median(dt)) if dt.size else 1.0
        window = max(1, round(cfg.stationary_window_s / max(period, 1e-3)))
        st = _detect_stationary(vx, vy, window, radius)
        if stationary is not None:
            # The caller's mask (CAN speed) is certain where it says "standing"; the GPS
            # detector adds standing stretches it misses. Their union matched best on the
            # embedded world (bench/match_speed.py --embedded).
            hint = np.asarray(stationary, dtype=bool).ravel()
            if hint.size != n:
                raise ValueError("stationary must have one entry per fix")
            st = st | hint[vidx]
        obs = _Observations.group(vt, vx, vy, st, cfg.max_gap_s)
        cand = self._observation_candidates(obs, fix_cand)
        has_cand = np.zeros(obs.size, dtype=bool)
        has_cand[cand.point] = True
        seq = np.flatnonzero(has_cand)  # observations the HMM sees, in time order
        row_of = np.full(obs.size, -1, dtype=np.int64)
        row_of[seq] = np.arange(seq.size)
        sel, chain_of = self._decode(obs, seq, cand, row_of)
        routes = self._routes(obs, seq, sel, chain_of)
        return self._assemble(t, x, y, lat, lon, status, vidx, obs, seq, sel, chain_of, routes)

    def _observation_candidates(
        self, obs: _Observations, fix_cand: EdgeCandidates
    ) -> EdgeCandidates:
        """Candidates per observation: a single fix keeps its own, a standing group is queried
        at its merged position."""
        cfg = self.config
        obs_of_fix = np.repeat(np.arange(obs.size), obs.count)
        single = obs.count[obs_of_fix[fix_cand.point]] == 1
        groups = np.flatnonzero(obs.count > 1)
        if groups.size == 0:
            return EdgeCandidates(
                obs_of_fix[fix_cand.point],
                fix_cand.edge,
                fix_cand.offset_m,
                fix_cand.distance_m,
                fix_cand.proj_x,
                fix_cand.proj_y,
            )
        gc = self.road_map.query_edges(
            obs.x[groups], obs.y[groups], cfg.radius_m, cfg.max_candidates
        )
        point = np.concatenate([obs_of_fix[fix_cand.point[single]], groups[gc.point]])
        order = np.argsort(point, kind="stable")  # both parts are sorted by distance within
        return EdgeCandidates(
            point[order],
            np.concatenate([fix_cand.edge[single], gc.edge])[order],
            np.concatenate([fix_cand.offset_m[single], gc.offset_m])[order],
            np.concatenate([fix_cand.distance_m[single], gc.distance_m])[order],
            np.concatenate([fix_cand.proj_x[single], gc.proj_x])[order],
            np.concatenate([fix_cand.proj_y[single], gc.proj_y])[order],
        )

    def _decode(
        self, obs: _Observations, seq: np.ndarray, cand: EdgeCandidates, row_of: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Viterbi over the observations with candidates: chosen candidate and chain of each."""
        cfg = self.config
        T = seq.size
        K = cfg.max_candidates
        ce = np.full((T, K), -1, dtype=np.int64)  # padded candidates (T, K)
        cs = np.zeros((T, K))
        cd = np.full((T, K), np.inf)
        if T:
            row = row_of[cand.point]
            start = np.ones(row.size, dtype=bool)
            start[1:] = row[1:] != row[:-1]
            ar_c = np.arange(row.size)
            col = ar_c - np.maximum.accumulate(np.where(start, ar_c, 0))
            ce[row, col] = cand.edge
            cs[row, col] = cand.offset_m
            cd[row, col] = cand.distance_m
        sig = cfg.sigma_z_m
        log_norm = math.log(sig * math.sqrt(2.0 * math.pi))
        # a standing group's median is sharper than one fix: sigma / sqrt(n), but at most
        # standing_gain times sharper, since real GPS errors are correlated in time
        gain = np.minimum(np.sqrt(obs.count[seq]), cfg.standing_gain)[:, None]
        em = 0.5 * (cd * gain / sig) ** 2 + log_norm - np.log(gain)
        L_max = cfg.max_skip + 1
        skip_cost = cfg.outlier_penalty + log_norm + math.log(cfg.beta_m)
        ox, oy = obs.x[seq], obs.y[seq]
        t_in, t_out = obs.t_in[seq], obs.t_out[seq]
        # stacked transition costs: block b holds lag L = L_max - b (oldest first), then one
        # "restart" row whose cost is carried by the previous best score
        tr = np.full((T, L_max * K + 1, K), np.inf)
        tr[:, -1, :] = 0.0
        for L in range(1, min(L_max, T - 1) + 1):
            b = L_max - L
            tr[L:, b * K : (b + 1) * K, :] = (
                self._transition_costs(ce, cs, ox, oy, t_in, t_out, L) + (L - 1) * skip_cost
            )
        score = np.full((T + L_max, K), np.inf)
        back = np.full((T, K), -1, dtype=np.int64)
        buf = np.empty(L_max * K + 1)
        if T:
            score[L_max] = em[0]
        brk = cfg.break_penalty
        ar = np.arange(K)
        for i in range(1, T):
            r = i + L_max
            buf[:-1] = score[r - L_max : r].ravel()
            buf[-1] = score[r - 1].min() + brk
            c = buf[:, None] + tr[i]
            j = c.argmin(axis=0)
            score[r] = c[j, ar] + em[i]
            back[i] = j
        # backtrack
        state = np.full(T, -1, dtype=np.int64)  # chosen candidate column, -1 = skipped
        chain_starts: list[int] = []
        i = T - 1
        j = int(np.argmin(score[T - 1 + L_max])) if T else 0
        while i >= 0:
            state[i] = j
            bj = int(back[i, j])
            if i == 0 or bj == L_max * K:
                chain_starts.append(i)
                i -= 1
                if i >= 0:
                    j = int(np.argmin(score[i + L_max]))
                continue
            i -= L_max - bj // K
            j = bj % K
        chain_starts.reverse()
        chain_of = np.full(T, -1, dtype=np.int64)
        bounds = [*chain_starts, T]
        for c in range(len(chain_starts)):
            chain_of[bounds[c] : bounds[c + 1]] = c
        took = state >= 0
        rows = np.arange(T)
        col = np.maximum(state, 0)
        sel = {
            "edge": np.where(took, ce[rows, col], -1),
            "offset": np.where(took, cs[rows, col], np.nan),
        }
        return sel, chain_of

    def _transition_costs(
        self,
        ce: np.ndarray,
        cs: np.ndarray,
        ox: np.ndarray,
        oy: np.ndarray,
        t_in: np.ndarray,
        t_out: np.ndarray,
        lag: int,
    ) -> np.ndarray:
        """Cost (T - lag, K, K) of moving from candidate i of observation k - lag to j of k.

        Dense over all candidate pairs (padding included): elementwise numpy on (T, K, K) arrays
        is cheaper than gathering the valid pairs first.
        """
        cfg = self.config
        gc = np.hypot(ox[lag:] - ox[:-lag], oy[lag:] - oy[:-lag])[:, None, None]
        dt = t_in[lag:] - t_out[:-lag]
        limit = np.minimum(cfg.max_speed_mps * dt, cfg.route_factor * gc[:, 0, 0])
        limit = np.where(dt > cfg.max_gap_s, -1.0, limit + cfg.route_slack_m)[:, None, None]
        e1 = ce[:-lag, :, None]
        e2 = ce[lag:, None, :]
        s1 = cs[:-lag, :, None]
        s2 = cs[lag:, None, :]
        d = self._route_distance(e1, s1, e2, s2, limit, gc)
        cost = np.abs(d - gc)
        cost *= 1.0 / cfg.beta_m
        cost += math.log(cfg.beta_m)
        # turning back onto the reverse edge costs extra, except at a dead end where it is the
        # only way on
        e1c = np.maximum(e1, 0)
        uturn = (e2 == self._rev[e1c]) & ~self._dead_end[self._v[e1c]]
        cost[uturn & np.isfinite(cost)] += cfg.uturn_penalty
        return cost

    def _route_distance(
        self,
        e1: np.ndarray,
        s1: np.ndarray,
        e2: np.ndarray,
        s2: np.ndarray,
        limit: np.ndarray,
        gc: np.ndarray,
    ) -> np.ndarray:
        """Signed route distance from (e1, s1) to (e2, s2) (broadcast); inf where none fits.

        Forward: ``s2 - s1`` along one edge, else leave e1 at its end node and enter e2 at its
        start node by the shortest path (UBODT). Backward jitter: when (e2, s2) lies at most
        ``reverse_tolerance_m`` *behind* (e1, s1) along the road (same edge, or e2 ends where e1
        starts), the distance is that negative number. Where both exist, the one closer to the
        straight-line distance ``gc`` wins (the HMM's own criterion). Edge -1 is padding (inf).
        """
        tol = self.config.reverse_tolerance_m
        e1c = np.maximum(e1, 0)
        e2c = np.maximum(e2, 0)
        valid = (e1 >= 0) & (e2 >= 0)
        same = (e1 == e2) & valid
        ds = s2 - s1
        d = np.where(same & (ds <= limit) & (ds >= -tol), ds, np.inf)
        rest = (self._len[e1c] - s1) + s2
        via = valid & ~(same & (ds >= -tol)) & (rest <= limit)
        src = np.broadcast_to(self._v[e1c], via.shape)[via]
        dst = np.broadcast_to(self._u[e2c], via.shape)[via]
        lim = np.broadcast_to(limit, via.shape)[via]
        rv = rest[via]
        total = rv + self._node_distance(src, dst, lim - rv)
        d[via] = np.where(total <= lim, total, np.inf)
        # backward across a node: e2 ends where e1 starts (not its own reverse: a U-turn)
        back_rest = (self._len[e2c] - s2) + s1
        cross = valid & ~same & (back_rest <= tol)
        if cross.any():
            cross &= (self._v[e2c] == self._u[e1c]) & (self._rev[e1c] != e2)
            back = -back_rest
            g = np.broadcast_to(gc, d.shape)
            better = cross & (np.abs(back - g) < np.abs(d - g))
            d[better] = back[better]
        return d

    def _node_distance(self, src: np.ndarray, dst: np.ndarray, need: np.ndarray) -> np.ndarray:
        """Shortest node-to-node distances up to ``need`` (UBODT, Dijkstra beyond its bound)."""
        dd = np.zeros(src.shape)
        diff = src != dst
        if diff.any():
            dd[diff], _ = self.ubodt.lookup(src[diff], dst[diff])
        beyond = diff & ~np.isfinite(dd) & (need > self.ubodt.delta_m)
        if beyond.any():
            usrc, inv = np.unique(src[beyond], return_inverse=True)
            lim = float(need[beyond].max())
            dist = dijkstra(self.road_map.graph, directed=True, indices=usrc, limit=lim)
            dd[beyond] = np.asarray(dist)[inv, dst[beyond]]
        return dd

    def _node_path(self, src: int, dst: int) -> list[int] | None:
        """Edges of the shortest path between two nodes (UBODT, else Dijkstra); None if none."""
        if src == dst:
            return []
        nodes = [dst]
        cur = dst
        while cur != src:
            _, p = self.ubodt.lookup_one(src, cur)
            if p < 0:
                break
            cur = p
            nodes.append(cur)
        if cur != src:  # beyond the table (a gap bridged by the Dijkstra fallback)
            _, pred = dijkstra(
                self.road_map.graph, directed=True, indices=src, return_predecessors=True
            )
            if pred[dst] < 0:
                return None
            nodes, cur = [dst], dst
            while cur != src:
                cur = int(pred[cur])
                nodes.append(cur)
        nodes.reverse()
        pair_edge = self._pair_edge
        return [pair_edge[(a, b)] for a, b in itertools.pairwise(nodes)]

    def _node_paths(self, src: np.ndarray, dst: np.ndarray) -> list[list[int] | None]:
        """:meth:`_node_path` for many pairs at once, from the UBODT alone: predecessors chased for
        all pairs together (one vectorised lookup per hop). None where the table has no path."""
        n = src.size
        out: list[list[int] | None] = [[] for _ in range(n)]
        idx = np.flatnonzero(src != dst)
        if idx.size == 0:
            return out
        s, cur = src[idx], dst[idx].copy()
        active = np.arange(idx.size)
        who: list[np.ndarray] = [active]
        node: list[np.ndarray] = [cur.copy()]
        failed = np.zeros(idx.size, dtype=bool)
        while active.size:
            _, p = self.ubodt.lookup(s[active], cur[active])
            bad = p < 0
            failed[active[bad]] = True
            active, p = active[~bad], p[~bad]
            cur[active] = p
            who.append(active)
            node.append(p)
            active = active[p != s[active]]
        w = np.concatenate(who)
        nd = np.concatenate(node)
        order = np.lexsort((-np.repeat(np.arange(len(who)), [a.size for a in who]), w))
        w, nd = w[order], nd[order]
        bounds = np.flatnonzero(np.diff(w)) + 1
        pair_edge = self._pair_edge
        for group, nodes in zip(np.split(w, bounds), np.split(nd, bounds), strict=True):
            j = int(group[0])
            k = int(idx[j])
            if failed[j]:
                out[k] = None
            else:
                nl = nodes.tolist()
                out[k] = [pair_edge[(a, b)] for a, b in itertools.pairwise(nl)]
        return out

    def _behind(self, head_e: int, head_s: float, e: int, s: float) -> float:
        """How far (e, s) lies behind the route head along the road, or inf beyond a bound.

        The bound is four reverse tolerances: each HMM step may jitter back by one tolerance, and
        a few such steps in a row (a standing car) must not be mistaken for a loop.
        """
        bound = 4.0 * self.config.reverse_tolerance_m
        if e == head_e:
            return head_s - s if 0.0 <= head_s - s <= bound else math.inf
        rest = float(self._len[e]) - s + head_s
        if rest > bound:
            return math.inf
        a, b = int(self._v[e]), int(self._u[head_e])
        back = rest + (0.0 if a == b else self.ubodt.lookup_one(a, b)[0])
        if back > bound:
            return math.inf
        hops = self._node_path(a, b)
        chain = [e, *(hops or []), head_e]
        if hops is None or any(self._rev[p] == q for p, q in itertools.pairwise(chain)):
            return math.inf  # only through a U-turn: that is not "behind"
        return back

    def _routes(
        self,
        obs: _Observations,
        seq: np.ndarray,
        sel: dict[str, np.ndarray],
        chain_of: np.ndarray,
    ) -> list[Route]:
        """Each chain's edge sequence and its smoothed time-position anchors."""
        tol = self.config.reverse_tolerance_m
        edge, off = sel["edge"], sel["offset"]
        routes: list[Route] = []
        n_chains = int(chain_of.max()) + 1 if chain_of.size else 0
        for c in range(n_chains):
            members = np.flatnonzero((chain_of == c) & (edge >= 0))
            # the route follows the furthest point reached (its head); a state a little behind
            # the head is jitter and does not extend the route
            me = edge[members]
            # paths between consecutive states, all at once; used when the head is the previous
            # state (the common case), else rebuilt from the head
            pre = self._node_paths(self._v[me[:-1]], self._u[me[1:]])
            head_e, head_s = int(me[0]), float(off[members[0]])
            head_is_prev = True
            path = [head_e]
            pos = [head_s]
            base = 0.0  # route coordinate of the start of path[-1]
            before_head_edge = False  # the last state lay before the head edge's start node
            for i, k in enumerate(members[1:]):
                e, s = int(edge[k]), float(off[k])
                back = self._behind(head_e, head_s, e, s)
                if back < math.inf:
                    pos.append(base + head_s - back)
                    before_head_edge = before_head_edge or e != head_e or back > head_s
                    head_is_prev = False
                    continue
                if e == head_e and s >= head_s:
                    pos.append(base + s)
                    head_s = s
                    head_is_prev = True
                    continue
                hops = pre[i] if head_is_prev else None
                if hops is None:
                    hops = self._node_path(int(self._v[head_e]), int(self._u[e]))
                via_head = float(self._len[head_e]) + (
                    sum(float(self._len[h]) for h in hops) if hops is not None else math.inf
                )
                retracted = False
                if (before_head_edge or head_s <= tol) and len(path) >= 2:
                    # the head overshot a node onto an edge the car never took (jitter of a slow
                    # or standing car): drop that edge if the route is shorter without it
                    alt = self._node_path(int(self._u[head_e]), int(self._u[e]))
                    if alt is not None and sum(float(self._len[h]) for h in alt) < via_head:
                        path.pop()
                        hops = alt
                        retracted = True
                if not retracted:
                    base += float(self._len[head_e])
                for h in hops or []:  # None: unreachable; the route jumps (never happens in a
                    path.append(h)  # chain, whose transitions all had a path)
                    base += float(self._len[h])
                path.append(e)
                pos.append(base + s)
                head_e, head_s = e, s
                before_head_edge = False
                head_is_prev = True
            edges = np.asarray(path, dtype=np.int64)
            starts = np.concatenate([[0.0], np.cumsum(self._len[edges])[:-1]])
            o = seq[members]
            t_in, t_out = obs.t_in[o], obs.t_out[o]
            long = t_out > t_in  # a standing group anchors both its first and its last time
            z = np.asarray(pos)
            anchor_t = np.concatenate([t_in, t_out[long]])
            anchor_z = np.concatenate([z, z[long]])
            count = obs.count[o].astype(np.float64)
            weight = np.concatenate([np.where(long, 0.5, 1.0) * count, 0.5 * count[long]])
            order = np.argsort(anchor_t, kind="stable")
            anchor_t, anchor_z, weight = anchor_t[order], anchor_z[order], weight[order]
            # smooth along the route (the route is fixed; only the timing is noisy), then make it
            # monotone: jitter of a slow or standing car pools to its mean instead of ratcheting
            # forward as a forward-only HMM would
            fit = _smooth_along_route(
                anchor_t, anchor_z, weight, self.config.sigma_z_m, self.config.smoothing_q
            )
            if fit.size > 1:
                fit = isotonic_regression(fit).x
            fit = np.clip(fit, 0.0, float(starts[-1] + self._len[edges[-1]]))
            routes.append(
                Route(
                    edges=edges,
                    edge_start_m=starts,
                    length_m=float(starts[-1] + self._len[edges[-1]]),
                    anchor_time_s=anchor_t,
                    anchor_position_m=fit,
                )
            )
        return routes

    def _assemble(
        self,
        t: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        lat: np.ndarray,
        lon: np.ndarray,
        status: np.ndarray,
        vidx: np.ndarray,
        obs: _Observations,
        seq: np.ndarray,
        sel: dict[str, np.ndarray],
        chain_of: np.ndarray,
        routes: list[Route],
    ) -> MatchResult:
        """Scatter the decoded observations back to the input fixes and place the others."""
        rm = self.road_map
        n = t.size
        edge = np.full(n, -1, dtype=np.int64)
        offset = np.full(n, np.nan)
        chain = np.full(n, -1, dtype=np.int64)
        rpos = np.full(n, np.nan)
        outlier = np.zeros(n, dtype=bool)
        break_before = np.zeros(n, dtype=bool)
        standing = np.zeros(n, dtype=bool)
        fix_obs = np.repeat(np.arange(obs.size), obs.count)  # observation of each valid fix
        standing[vidx] = obs.count[fix_obs] > 1
        row_of = np.full(obs.size, -1, dtype=np.int64)
        row_of[seq] = np.arange(seq.size)
        frow = row_of[fix_obs]  # HMM row of each valid fix, -1 without candidates
        in_hmm = frow >= 0
        took = np.zeros(vidx.size, dtype=bool)
        took[in_hmm] = sel["edge"][frow[in_hmm]] >= 0
        mi = vidx[took]
        chain[mi] = chain_of[frow[took]]
        status[mi] = MatchStatus.MATCHED
        outlier[vidx[in_hmm & ~took]] = True
        for c, route in enumerate(routes):
            if c > 0:
                first_row = np.flatnonzero((chain_of == c) & (sel["edge"] >= 0))[0]
                break_before[vidx[obs.first[seq[first_row]]]] = True
            # fixes inside the chain's span without their own state: interpolate along the route
            inside = (
                (chain < 0)
                & (status != MatchStatus.INVALID)
                & (t > route.start_time_s)
                & (t < route.end_time_s)
            )
            idx = np.flatnonzero(inside)
            chain[idx] = c
            rpos[idx] = route.position_at(t[idx])
            status[idx] = MatchStatus.INTERPOLATED
            mine = np.flatnonzero(chain == c)
            rpos[mine] = route.position_at(t[mine])
            _, edge[mine], offset[mine] = route.locate(rpos[mine])
        have = edge >= 0
        mx = np.full(n, np.nan)
        my = np.full(n, np.nan)
        heading = np.full(n, np.nan)
        if have.any():
            mx[have], my[have], heading[have] = rm.point_at(edge[have], offset[have])
        mlat, mlon = rm.to_latlon(mx, my)
        return MatchResult(
            road_map=rm,
            config=self.config,
            time_s=t,
            lat=lat,
            lon=lon,
            x=x,
            y=y,
            status=status,
            matched_x=mx,
            matched_y=my,
            matched_lat=mlat,
            matched_lon=mlon,
            edge=edge,
            osm_way_id=np.where(have, rm.edge_way_id[np.maximum(edge, 0)], -1),
            offset_m=offset,
            heading_rad=heading,
            distance_m=np.where(have, np.hypot(x - mx, y - my), np.nan),
            chain=chain,
            route_position_m=rpos,
            break_before=break_before,
            outlier=outlier,
            standing=standing,
            routes=routes,
        )


@dataclass(frozen=True)
class _Observations:
    """HMM observations: single fixes, or a run of fixes of a standing car merged into one.

    Members of observation k are the valid fixes ``first[k] : first[k] + count[k]``; its position
    is their 20 %-trimmed mean and its time span ``t_in[k]..t_out[k]``.
    """

    x: np.ndarray
    y: np.ndarray
    t_in: np.ndarray
    t_out: np.ndarray
    first: np.ndarray
    count: np.ndarray

    @property
    def size(self) -> int:
        return int(self.x.size)

    @classmethod
    def group(
        cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, standing: np.ndarray, max_gap_s: float
    ) -> _Observations:
        n = t.size
        start = np.ones(n, dtype=bool)
        if n > 1:
            start[1:] = ~(standing[1:] & standing[:-1] & (np.diff(t) <= max_gap_s))
        first = np.flatnonzero(start)
        count = np.diff(np.append(first, n))
        ox = x[first].copy()
        oy = y[first].copy()
        for k in np.flatnonzero(count > 1):
            sl = slice(first[k], first[k] + count[k])
            ox[k] = _trimmed_mean(x[sl])
            oy[k] = _trimmed_mean(y[sl])
        return cls(ox, oy, t[first], t[first + count - 1], first, count)


def _trimmed_mean(v: np.ndarray, cut: float = 0.2) -> float:
    """Mean without the lowest and highest ``cut`` share: near the mean's precision on Gaussian
    noise, robust to the odd urban outlier (the median wastes a third of the fixes)."""
    v = np.sort(v)
    k = int(cut * v.size)
    return float(v[k : v.size - k].mean())


def _smooth_along_route(
    t: np.ndarray, z: np.ndarray, w: np.ndarray, sigma_m: float, q: float
) -> np.ndarray:
    """Penalised least-squares smoothing of route coordinates ``z`` over time ``t``.

    Minimises ``sum w (p - z)^2 / sigma^2 + sum dv^2 / (q * dt)``, the MAP track of a vehicle whose
    acceleration is white noise of density ``q`` (m^2/s^3) seen through along-track errors of
    ``sigma_m``; dv are the velocity changes between consecutive anchors. A pentadiagonal solve
    (Whittaker smoother for uneven spacing), then one Huber reweighting pass against outliers.
    """
    n = t.size
    if n < 3 or q <= 0:
        return z.copy()
    h = np.maximum(np.diff(t), 0.05)
    a = 1.0 / h[:-1]
    c = 1.0 / h[1:]
    b = -(a + c)
    cw = 1.0 / (q * 0.5 * (h[:-1] + h[1:]))
    pen_main = np.zeros(n)
    pen_main[:-2] += cw * a * a
    pen_main[1:-1] += cw * b * b
    pen_main[2:] += cw * c * c
    off1 = np.zeros(n - 1)
    off1[:-1] += cw * a * b
    off1[1:] += cw * b * c
    off2 = cw * a * c
    ab = np.zeros((3, n))
    ab[0, 2:] = off2
    ab[1, 1:] = off1
    inv_var = 1.0 / sigma_m**2
    ww = w.astype(np.float64)
    p = z
    for _ in range(2):
        ab[2] = pen_main + ww * inv_var
        p = solveh_banded(ab, ww * inv_var * z, check_finite=False)
        r = np.abs(z - p)
        ww = w * np.minimum(1.0, 2.0 * sigma_m / np.maximum(r, 1e-9))
    return p


def _noise_estimate(cand: EdgeCandidates, n_fixes: int, default_m: float) -> float:
    """Per-axis GPS noise of a trace, Newson & Krumm's robust estimate: 1.4826 x the median
    distance from each fix to its nearest road (``default_m`` with fewer than 10 fixes)."""
    if cand.point.size == 0:
        return default_m
    first = np.ones(cand.point.size, dtype=bool)
    first[1:] = cand.point[1:] != cand.point[:-1]
    nearest = cand.distance_m[first]
    if nearest.size < 10:
        return default_m
    return float(1.4826 * np.median(nearest))


def _detect_stationary(x: np.ndarray, y: np.ndarray, window: int, radius_m: float) -> np.ndarray:
    """Fixes of a (probably) standing car, from the GPS alone.

    A fix is standing when the mean of the ``window`` fixes before it and the mean of the
    ``window`` fixes after it lie within ``radius_m`` of each other: averaging tames the noise,
    while a car moving at v separates the means by about ``(window + 1) * v * period``.
    """
    n = x.size
    if radius_m <= 0 or window < 1 or n < 3:
        return np.zeros(n, dtype=bool)
    cx = np.concatenate([[0.0], np.cumsum(x)])
    cy = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(n)
    lo = np.maximum(i - window, 0)
    hi = np.minimum(i + 1 + window, n)
    nb = i - lo
    na = hi - (i + 1)
    bx = np.where(nb > 0, (cx[i] - cx[lo]) / np.maximum(nb, 1), x)
    by = np.where(nb > 0, (cy[i] - cy[lo]) / np.maximum(nb, 1), y)
    ax = np.where(na > 0, (cx[hi] - cx[i + 1]) / np.maximum(na, 1), x)
    ay = np.where(na > 0, (cy[hi] - cy[i + 1]) / np.maximum(na, 1), y)
    return np.hypot(ax - bx, ay - by) < radius_m


def distinct_fix_rows(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Indices of the rows where a new GPS fix starts (finite and different from the row before)."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    finite = np.isfinite(lat) & np.isfinite(lon)
    if lat.size == 0:
        return np.zeros(0, dtype=np.int64)
    change = np.ones(lat.size, dtype=bool)
    change[1:] = (lat[1:] != lat[:-1]) | (lon[1:] != lon[:-1])
    return np.flatnonzero(finite & change)
