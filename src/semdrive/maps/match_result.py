"""What the map matcher hands back: per-fix results, per-row matches and each chain's route.

Kept apart from the matcher so that consumers of matched traces (route tracks, features, CSV
writers) depend on the result types alone, not on the HMM.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from semdrive.maps.roadmap import RoadMap

if TYPE_CHECKING:
    from semdrive.maps.matching import MatcherConfig


class MatchStatus(IntEnum):
    """What the matcher made of one input fix or row."""

    MATCHED = 0  # decoded by Viterbi onto one of its (or its standing group's) candidates
    INTERPOLATED = 1  # inside a matched chain, but skipped as an outlier or without candidates:
    #                   its position is interpolated along the route by time
    UNMATCHED = 2  # outside every chain (off the map, or an isolated fix with no usable route)
    INVALID = 3  # NaN/inf time or coordinates, or a time not after the previous valid time


def increasing_mask(t: np.ndarray) -> np.ndarray:
    """Finite times strictly after every earlier finite time: the times that are not INVALID
    (fixes and rows must move forward in time to be placed on a route)."""
    finite = np.isfinite(t)
    if t.size == 0:
        return finite
    running = np.maximum.accumulate(np.where(finite, t, -np.inf))
    prev = np.concatenate([[-np.inf], running[:-1]])
    return finite & (t > prev)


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
        status[~increasing_mask(t)] = MatchStatus.INVALID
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
