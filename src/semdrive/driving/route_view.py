"""What a driver knows of its route: the semantic map features and the route renders at the
ego's place on the human's planned route, through the pipeline's own feature and render code.

The planned route is the human's chapter, map-matched from the human's true positions (the
road map's edges, extended ahead and behind like the features stage does). The ``here*``
features depend only on the place along that route, so they are computed once per chapter on
a fine grid of route positions (``grid_m``) and looked up per step; the renders are drawn per
step at the ego's matched position (HERE-style) or at its simulated, lagged GPS fix
(TomTom-like), at the features stage's size and then resized like the DataModule does.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import NamedTuple

import cv2
import numpy as np
import shapely
from shapely.geometry import LineString

from semdrive.dataset.encoding import encode_semantic_features
from semdrive.maps.annotate import AnnotateConfig, annotator_for
from semdrive.maps.matching import MapMatcher
from semdrive.maps.render import RenderConfig
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.route import RoutePath, RouteTrack

#: How far behind / ahead of the last known route position a new position is searched (m): a
#: route may pass the same place twice, a car moves a few metres per step.
SEARCH_BEHIND_M = 30.0
SEARCH_AHEAD_M = 80.0


def planned_route(
    road_map: RoadMap, matcher: MapMatcher, time_s: np.ndarray, lat: np.ndarray, lon: np.ndarray
) -> RoutePath:
    """The road-map path of a driven trace (1 Hz fixes of the true positions are enough):
    the matched chains' edges joined in order, extended ahead and behind."""
    fix = np.zeros(len(time_s), dtype=bool)
    fix[::10] = True
    held = np.maximum.accumulate(np.where(fix, np.arange(len(time_s)), 0))
    result, _ = matcher.match_held_fixes(time_s, lat[held], lon[held])
    edges: list[int] = []
    for route in result.routes:
        for edge in route.edges.tolist():
            if not edges or edges[-1] != edge:
                edges.append(int(edge))
    if not edges:
        raise ValueError("the human's trace of this chapter could not be matched to the map")
    return RoutePath.from_edges(road_map, np.asarray(edges, dtype=np.int64))


class RouteView:
    """The semantic map vector and the renders along one chapter's planned route."""

    def __init__(
        self,
        road_map: RoadMap,
        path: RoutePath,
        free_flow_kmh_by_way: Mapping[int, float] | None,
        render_size_px: int,
        model_render_px: int,
        grid_m: float = 0.5,
    ) -> None:
        self.road_map = road_map
        self.path = path
        self.grid_m = grid_m
        config = AnnotateConfig(render=replace(RenderConfig(), size_px=int(render_size_px)))
        self.annotator = annotator_for(road_map, config)
        grid = np.arange(0.0, path.length_m, grid_m)
        track = RouteTrack(paths=[path], path_index=np.zeros(grid.size, np.int64), s_m=grid)
        table = self.annotator.features(track, free_flow_kmh_by_way)
        self.features_table = table
        self.encoded = encode_semantic_features(table).values
        self.model_render_px = int(model_render_px)
        self.line = LineString(path.xy)
        self._buffer = np.empty((render_size_px, render_size_px, 3), np.uint8)

    # ---- the place on the route -------------------------------------------------------------

    def locate(self, x_m: float, y_m: float, near_s_m: float | None = None) -> tuple[float, float]:
        """(route position s, distance from the route) of a road-map point, searched near
        ``near_s_m`` when given (the previous position), else along the whole route."""
        point = shapely.Point(x_m, y_m)
        if near_s_m is None:
            s = float(self.line.project(point))
        else:
            s0 = max(0.0, near_s_m - SEARCH_BEHIND_M)
            s1 = min(self.path.length_m, near_s_m + SEARCH_AHEAD_M)
            window = self.path.polyline(s0, s1)
            s = s0 + float(LineString(window).project(point)) if len(window) >= 2 else s0
        px, py = self.path.point_at(s)
        return s, math.hypot(float(px) - x_m, float(py) - y_m)

    def features_at(self, s_m: float) -> np.ndarray:
        """The encoded semantic map vector n_t at route position ``s_m``."""
        k = min(max(round(s_m / self.grid_m), 0), len(self.encoded) - 1)
        return self.encoded[k]

    # ---- renders ----------------------------------------------------------------------------

    def _resize(self, image: np.ndarray) -> np.ndarray:
        n = self.model_render_px
        if image.shape[0] == n:
            return image.copy()
        return cv2.resize(image, (n, n), interpolation=cv2.INTER_AREA)

    def here(self, s_m: float) -> np.ndarray:
        """The HERE-style render at the matched position ``s_m`` (heading up), model size."""
        x, y = self.path.point_at(s_m)
        heading = float(self.path.heading_at(s_m))
        image = self.annotator.here_renderer.render(
            float(x), float(y), heading, self.path, s_m, self._buffer
        )
        return self._resize(image)

    def tomtom(self, gps_x_m: float, gps_y_m: float, gps_heading_rad: float, s_m: float):
        """The TomTom-like render: centred on a (lagged) raw GPS fix, rotated by the GPS
        track's heading, the route split at that moment's matched position; model size."""
        image = self.annotator.tomtom_renderer.render(
            gps_x_m, gps_y_m, gps_heading_rad, self.path, s_m, self._buffer
        )
        return self._resize(image)


class Fix(NamedTuple):
    """A GPS fix in road-map metres and WGS84, and whether it arrived this step."""

    x_m: float
    y_m: float
    lat: float
    lon: float
    new: bool


class GpsReceiver:
    """The ego's GPS: its true position plus the recording's own error at the same chapter
    time, with a new fix wherever the recording had one and the last fix held in between
    (1 Hz). ``locate`` maps net metres to (road-map x, y, lat, lon)."""

    def __init__(
        self,
        error_xy_m: np.ndarray,
        new_fix: np.ndarray,
        locate: Callable[[float, float], tuple[float, float, float, float]],
    ) -> None:
        self.error_xy_m = np.asarray(error_xy_m, dtype=np.float64)
        self.new_fix = np.asarray(new_fix, dtype=bool)
        self.locate = locate
        self.fix: tuple[float, float, float, float] | None = None
        self._last_row = -1

    def read(self, row: int, x_m: float, y_m: float) -> Fix:
        """The fix at log row ``row`` for an ego at net metres (x, y)."""
        row = min(row, len(self.new_fix) - 1)
        new = self.fix is None or bool(self.new_fix[self._last_row + 1 : row + 1].any())
        if new:
            dx, dy = self.error_xy_m[row]
            self.fix = self.locate(x_m + dx, y_m + dy)
        self._last_row = max(self._last_row, row)
        return Fix(*self.fix, new)

    def reset(self) -> None:
        """After an intervention: the next read is a new fix."""
        self.fix = None


class GpsRouteCursor:
    """The ego's place on its route from its GPS alone, as a navigation system knows it: each
    new fix, the last ``window`` fixes are map-matched again (the pipeline's HMM matcher) and
    the newest matched position is located on the route; in between, the position is dead-
    reckoned with the car's own speed."""

    def __init__(self, matcher: MapMatcher, route: RouteView, window: int = 20) -> None:
        self.matcher = matcher
        self.route = route
        self.fixes: deque[tuple[float, float, float]] = deque(maxlen=window)
        self.s_m: float | None = None
        self._time_s = 0.0

    def update(
        self, time_s: float, fix_lat: float, fix_lon: float, new: bool, speed_mps: float
    ) -> float | None:
        """The route position at ``time_s`` (None until the first fix is matched)."""
        if self.s_m is not None:
            self.s_m += speed_mps * (time_s - self._time_s)
        self._time_s = time_s
        if new:
            self.fixes.append((time_s, fix_lat, fix_lon))
            t, lat, lon = (np.array(v) for v in zip(*self.fixes, strict=True))
            _, rows = self.matcher.match_held_fixes(t, lat, lon)
            if rows.chain[-1] >= 0 and np.isfinite(rows.matched_x[-1]):
                self.s_m, _ = self.route.locate(
                    float(rows.matched_x[-1]), float(rows.matched_y[-1]), self.s_m
                )
        return self.s_m

    def reset(self) -> None:
        self.fixes.clear()
        self.s_m = None
