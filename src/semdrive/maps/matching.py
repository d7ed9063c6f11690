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
* **Route distances** come from an upper-bounded origin-destination table
  (:class:`~semdrive.maps.ubodt.Ubodt`, the idea of FMM, Yang & Gidofalvi 2018): bounded Dijkstra
  from every node once, stored in an open-addressing hash table that is probed for all candidate
  pairs of a trace at once (numpy, no per-pair Python). Steps whose plausible route is longer than
  the table's bound (time gaps) fall back to a bounded Dijkstra from just their source nodes.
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

This module holds the model (:class:`MatcherConfig`, :class:`MapMatcher`); its parts live apart:
the result types in :mod:`semdrive.maps.match_result`, the shortest-path table in
:mod:`semdrive.maps.ubodt`, observations and the standing-car detector in
:mod:`semdrive.maps.observations`, the Viterbi recursion in :mod:`semdrive.maps.viterbi` and the
along-route smoother in :mod:`semdrive.maps.route_smoothing`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from semdrive.maps.match_result import MatchResult, MatchStatus, Route, RowMatch, increasing_mask
from semdrive.maps.observations import (
    Observations,
    detect_stationary,
    distinct_fix_rows,
    noise_estimate,
)
from semdrive.maps.roadmap import EdgeCandidates, RoadMap
from semdrive.maps.route_smoothing import route_anchors
from semdrive.maps.ubodt import Ubodt
from semdrive.maps.viterbi import viterbi_backtrack, viterbi_forward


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


# ---------------------------------------------------------------------- the matcher
class MapMatcher:
    """Newson & Krumm HMM map matcher over one road map.

    Construction builds the shortest-path table (:class:`~semdrive.maps.ubodt.Ubodt`) once;
    ``match`` is then cheap and can be called for any number of traces. Pass a prebuilt ``ubodt``
    to share it between matchers.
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
        status = np.full(t.size, MatchStatus.UNMATCHED, dtype=np.int8)
        valid = increasing_mask(t) & np.isfinite(x) & np.isfinite(y)
        status[~valid] = MatchStatus.INVALID  # left out; it cannot disturb the others
        vidx = np.flatnonzero(valid)
        vx, vy, vt = x[vidx], y[vidx], t[vidx]
        fix_cand = self.road_map.query_edges(vx, vy, cfg.radius_m, cfg.max_candidates)
        standing = self._standing_fixes(vt, vx, vy, fix_cand, stationary, vidx, t.size)
        obs = Observations.group(vt, vx, vy, standing, cfg.max_gap_s)
        decoding = self._decode(obs, self._observation_candidates(obs, fix_cand))
        routes = self._routes(obs, decoding)
        return self._assemble(t, x, y, lat, lon, status, vidx, obs, decoding, routes)

    def _standing_fixes(
        self,
        vt: np.ndarray,
        vx: np.ndarray,
        vy: np.ndarray,
        fix_cand: EdgeCandidates,
        stationary: np.ndarray | None,
        vidx: np.ndarray,
        n_fixes: int,
    ) -> np.ndarray:
        """Which valid fixes are of a standing car: the GPS detector's finds, plus the caller's
        ``stationary`` mask (one entry per input fix) where given."""
        cfg = self.config
        radius = cfg.stationary_radius_m
        if radius is None:
            radius = cfg.stationary_noise_factor * noise_estimate(
                fix_cand, vidx.size, cfg.sigma_z_m
            )
        dt = np.diff(vt)
        period = float(np.median(dt)) if dt.size else 1.0
        window = max(1, round(cfg.stationary_window_s / max(period, 1e-3)))
        standing = detect_stationary(vx, vy, window, radius)
        if stationary is not None:
            # The caller's mask (CAN speed) is certain where it says "standing"; the GPS
            # detector adds standing stretches it misses. Their union matched best on the
            # embedded world (bench/match_speed.py --embedded).
            hint = np.asarray(stationary, dtype=bool).ravel()
            if hint.size != n_fixes:
                raise ValueError("stationary must have one entry per fix")
            standing = standing | hint[vidx]
        return standing

    def _observation_candidates(
        self, obs: Observations, fix_cand: EdgeCandidates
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

    def _decode(self, obs: Observations, cand: EdgeCandidates) -> _Decoding:
        """Viterbi over the observations with candidates: chosen candidate and chain of each."""
        has_cand = np.zeros(obs.size, dtype=bool)
        has_cand[cand.point] = True
        seq = np.flatnonzero(has_cand)  # observations the HMM sees, in time order
        row_of = np.full(obs.size, -1, dtype=np.int64)
        row_of[seq] = np.arange(seq.size)
        ce, cs, cd = self._padded_candidates(seq.size, cand, row_of)
        log_norm = math.log(self.config.sigma_z_m * math.sqrt(2.0 * math.pi))
        em = self._emission_costs(obs.count[seq], cd, log_norm)
        tr = self._stacked_transition_costs(obs, seq, ce, cs, log_norm)
        lags = self.config.max_skip + 1
        score, back = viterbi_forward(em, tr, lags, self.config.break_penalty)
        state, chain = viterbi_backtrack(score, back, lags)
        took = state >= 0
        rows = np.arange(seq.size)
        col = np.maximum(state, 0)
        return _Decoding(
            seq=seq,
            row_of=row_of,
            edge=np.where(took, ce[rows, col], -1),
            offset_m=np.where(took, cs[rows, col], np.nan),
            chain=chain,
        )

    def _padded_candidates(
        self, n_rows: int, cand: EdgeCandidates, row_of: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidates as dense (rows, max_candidates) arrays of edge (-1 = padding), offset and
        distance (inf = padding), so that Viterbi runs on whole rows."""
        K = self.config.max_candidates
        ce = np.full((n_rows, K), -1, dtype=np.int64)
        cs = np.zeros((n_rows, K))
        cd = np.full((n_rows, K), np.inf)
        if n_rows:
            row = row_of[cand.point]
            start = np.ones(row.size, dtype=bool)
            start[1:] = row[1:] != row[:-1]
            ar_c = np.arange(row.size)
            col = ar_c - np.maximum.accumulate(np.where(start, ar_c, 0))
            ce[row, col] = cand.edge
            cs[row, col] = cand.offset_m
            cd[row, col] = cand.distance_m
        return ce, cs, cd

    def _emission_costs(self, count: np.ndarray, cd: np.ndarray, log_norm: float) -> np.ndarray:
        """Gaussian emission cost of each candidate from its distance to the observation."""
        cfg = self.config
        # a standing group's median is sharper than one fix: sigma / sqrt(n), but at most
        # standing_gain times sharper, since real GPS errors are correlated in time
        gain = np.minimum(np.sqrt(count), cfg.standing_gain)[:, None]
        return 0.5 * (cd * gain / cfg.sigma_z_m) ** 2 + log_norm - np.log(gain)

    def _stacked_transition_costs(
        self,
        obs: Observations,
        seq: np.ndarray,
        ce: np.ndarray,
        cs: np.ndarray,
        log_norm: float,
    ) -> np.ndarray:
        """Transition costs (rows, (max_skip + 1) * K + 1, K) into each row, for one Viterbi step.

        Block b holds lag L = lags - b, lags = max_skip + 1 (oldest first; a lag skips L - 1
        observations as outliers), then one "restart" row whose cost is carried by the previous
        best score (see :mod:`semdrive.maps.viterbi`).
        """
        cfg = self.config
        T, K = ce.shape
        lags = cfg.max_skip + 1
        skip_cost = cfg.outlier_penalty + log_norm + math.log(cfg.beta_m)
        ox, oy = obs.x[seq], obs.y[seq]
        t_in, t_out = obs.t_in[seq], obs.t_out[seq]
        tr = np.full((T, lags * K + 1, K), np.inf)
        tr[:, -1, :] = 0.0
        for L in range(1, min(lags, T - 1) + 1):
            b = lags - L
            tr[L:, b * K : (b + 1) * K, :] = (
                self._transition_costs(ce, cs, ox, oy, t_in, t_out, L) + (L - 1) * skip_cost
            )
        return tr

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

    def _routes(self, obs: Observations, decoding: _Decoding) -> list[Route]:
        """Each chain's edge sequence and its smoothed time-position anchors."""
        cfg = self.config
        routes: list[Route] = []
        n_chains = int(decoding.chain.max()) + 1 if decoding.chain.size else 0
        for c in range(n_chains):
            members = np.flatnonzero((decoding.chain == c) & (decoding.edge >= 0))
            path, pos = self._chain_path(decoding.edge[members], decoding.offset_m[members])
            edges = np.asarray(path, dtype=np.int64)
            starts = np.concatenate([[0.0], np.cumsum(self._len[edges])[:-1]])
            length = float(starts[-1] + self._len[edges[-1]])
            o = decoding.seq[members]
            anchor_t, anchor_p = route_anchors(
                obs.t_in[o],
                obs.t_out[o],
                obs.count[o],
                np.asarray(pos),
                length,
                cfg.sigma_z_m,
                cfg.smoothing_q,
            )
            routes.append(
                Route(
                    edges=edges,
                    edge_start_m=starts,
                    length_m=length,
                    anchor_time_s=anchor_t,
                    anchor_position_m=anchor_p,
                )
            )
        return routes

    def _chain_path(
        self, state_edge: np.ndarray, state_offset: np.ndarray
    ) -> tuple[list[int], list[float]]:
        """The edges one chain drove, and the route coordinate of each of its decoded states.

        The route follows the furthest point reached (its head); a state a little behind the head
        is jitter and does not extend the route.
        """
        tol = self.config.reverse_tolerance_m
        # paths between consecutive states, all at once; used when the head is the previous
        # state (the common case), else rebuilt from the head
        pre = self._node_paths(self._v[state_edge[:-1]], self._u[state_edge[1:]])
        head_e, head_s = int(state_edge[0]), float(state_offset[0])
        head_is_prev = True
        path = [head_e]
        pos = [head_s]
        base = 0.0  # route coordinate of the start of path[-1]
        before_head_edge = False  # the last state lay before the head edge's start node
        for i in range(1, state_edge.size):
            e, s = int(state_edge[i]), float(state_offset[i])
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
            may_retract = (before_head_edge or head_s <= tol) and len(path) >= 2
            hops, retracted = self._hops_onto(
                head_e, e, pre[i - 1] if head_is_prev else None, may_retract
            )
            if retracted:
                path.pop()
            else:
                base += float(self._len[head_e])
            for h in hops or []:  # None: unreachable; the route jumps (never happens in a
                path.append(h)  # chain, whose transitions all had a path)
                base += float(self._len[h])
            path.append(e)
            pos.append(base + s)
            head_e, head_s = e, s
            before_head_edge = False
            head_is_prev = True
        return path, pos

    def _hops_onto(
        self, head_e: int, e: int, hops: list[int] | None, may_retract: bool
    ) -> tuple[list[int] | None, bool]:
        """Edges leading from the head edge ``head_e`` on to edge ``e`` (``hops`` if known), and
        whether they start at the head edge's start node instead, dropping the head edge.

        With ``may_retract``, the head may have overshot a node onto an edge the car never took
        (jitter of a slow or standing car): that edge is dropped if the route is shorter without.
        """
        if hops is None:
            hops = self._node_path(int(self._v[head_e]), int(self._u[e]))
        if not may_retract:
            return hops, False
        via_head = float(self._len[head_e]) + (
            self._path_length(hops) if hops is not None else math.inf
        )
        alt = self._node_path(int(self._u[head_e]), int(self._u[e]))
        if alt is not None and self._path_length(alt) < via_head:
            return alt, True
        return hops, False

    def _path_length(self, edges: list[int]) -> float:
        return sum(float(self._len[h]) for h in edges)

    def _assemble(
        self,
        t: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        lat: np.ndarray,
        lon: np.ndarray,
        status: np.ndarray,
        vidx: np.ndarray,
        obs: Observations,
        decoding: _Decoding,
        routes: list[Route],
    ) -> MatchResult:
        """Scatter the decoded observations back to the input fixes and place the others."""
        rm = self.road_map
        n = t.size
        chain, outlier, standing = _scatter_states(status, vidx, obs, decoding)
        edge, offset, rpos, break_before = _place_on_routes(
            t, status, chain, vidx, obs, decoding, routes
        )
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
class _Decoding:
    """Viterbi's choice per HMM row: the observations with candidates, in time order."""

    seq: np.ndarray  # observation of each row
    row_of: np.ndarray  # row of each observation, -1 for one without candidates
    edge: np.ndarray  # chosen directed edge, -1 where skipped as an outlier
    offset_m: np.ndarray  # offset along it, NaN where skipped
    chain: np.ndarray  # chain of each row (the HMM restarted between chains)


def _scatter_states(
    status: np.ndarray, vidx: np.ndarray, obs: Observations, decoding: _Decoding
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chain, outlier and standing flags per input fix from the decoded observations; the fixes
    whose observation Viterbi decoded become MATCHED in ``status`` (in place)."""
    n = status.size
    chain = np.full(n, -1, dtype=np.int64)
    outlier = np.zeros(n, dtype=bool)
    standing = np.zeros(n, dtype=bool)
    fix_obs = np.repeat(np.arange(obs.size), obs.count)  # observation of each valid fix
    standing[vidx] = obs.count[fix_obs] > 1
    frow = decoding.row_of[fix_obs]  # HMM row of each valid fix, -1 without candidates
    in_hmm = frow >= 0
    took = np.zeros(vidx.size, dtype=bool)
    took[in_hmm] = decoding.edge[frow[in_hmm]] >= 0
    mi = vidx[took]
    chain[mi] = decoding.chain[frow[took]]
    status[mi] = MatchStatus.MATCHED
    outlier[vidx[in_hmm & ~took]] = True
    return chain, outlier, standing


def _place_on_routes(
    t: np.ndarray,
    status: np.ndarray,
    chain: np.ndarray,
    vidx: np.ndarray,
    obs: Observations,
    decoding: _Decoding,
    routes: list[Route],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Edge, offset and route position of every fix in a chain, and the chain-break flags.

    Fixes inside a chain's span without a state of their own (outliers, no candidates) join the
    chain as INTERPOLATED (``chain`` and ``status`` are updated in place).
    """
    n = t.size
    edge = np.full(n, -1, dtype=np.int64)
    offset = np.full(n, np.nan)
    rpos = np.full(n, np.nan)
    break_before = np.zeros(n, dtype=bool)
    for c, route in enumerate(routes):
        if c > 0:
            first_row = np.flatnonzero((decoding.chain == c) & (decoding.edge >= 0))[0]
            break_before[vidx[obs.first[decoding.seq[first_row]]]] = True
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
    return edge, offset, rpos, break_before
