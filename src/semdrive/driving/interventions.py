"""The safety driver: when a drive needs an intervention, and where the car is put back.

An intervention is what a safety driver of a real test car does when the system fails: take
over when the car has left the road, has left its route (a wrong turn, the other carriageway)
or has stood still for too long with nothing to wait for, and hand back once the car is on its
route again. Standing counts towards "stuck" only while nothing excuses it (a red light, a
road user ahead): an excuse pauses the count, and only motion restarts it, so a car that stands
at a green light or on a clear road is stuck after ``stuck_s`` whatever passes by meanwhile.
Here the car is put back on the human's path at the place it had got to, heading along the
path, at the human's speed there (at least walking pace, so a model that only stood still
gets going again); NVIDIA PilotNet's autonomy charges each intervention 6 s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
import shapely
from shapely.geometry import LineString

from semdrive.driving.infractions import EpisodeCounter
from semdrive.driving.vehicle import VehicleState

#: The slowest speed (m/s) the car is handed back at.
RESTART_SPEED_MPS = 1.0


class PathCursor:
    """Progress along a polyline, searched near the last position (a route may pass the same
    place twice; a car moves metres per step)."""

    def __init__(self, xy: np.ndarray, behind_m: float = 30.0, ahead_m: float = 80.0) -> None:
        xy = np.asarray(xy, dtype=np.float64)
        keep = np.r_[True, np.hypot(*np.diff(xy, axis=0).T) > 1e-6]  # standing: one vertex
        self.xy = xy[keep]
        self.line = LineString(self.xy)
        self.vertex_s_m = np.r_[0.0, np.cumsum(np.hypot(*np.diff(self.xy, axis=0).T))]
        self.length_m = float(self.vertex_s_m[-1])
        self.behind_m, self.ahead_m = behind_m, ahead_m
        self.s_m = 0.0

    def locate(self, x_m: float, y_m: float) -> tuple[float, float]:
        """(progress, distance from the path) of a point; moves the cursor there."""
        s = self.vertex_s_m
        i0 = max(0, int(np.searchsorted(s, self.s_m - self.behind_m, side="right")) - 1)
        i1 = min(len(s), int(np.searchsorted(s, self.s_m + self.ahead_m, side="left")) + 1)
        point = shapely.Point(x_m, y_m)
        if i1 - i0 < 2:
            window, start = self.line, 0.0
        else:  # only the vertices near the last place: a small line is cheap to project on
            window, start = LineString(self.xy[i0:i1]), float(s[i0])
        self.s_m = start + float(window.project(point))
        return self.s_m, float(point.distance(self.line.interpolate(self.s_m)))

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """(x, y, heading) of the path at progress ``s_m``."""
        a = self.line.interpolate(max(0.0, s_m - 1.0))
        b = self.line.interpolate(min(self.length_m, s_m + 1.0))
        here = self.line.interpolate(s_m)
        return here.x, here.y, math.atan2(b.y - a.y, b.x - a.x)


class StuckTimer:
    """Time a car has stood without an excuse, since it last moved.

    Standing with an excuse (a red light, a leader) pauses the count; moving restarts it. Fires
    once when the count reaches ``limit_s``."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.idle_s = 0.0
        self.idle = False
        self._fired = False
        self._last_s: float | None = None

    def update(self, t: float, *, standing: bool, excused: bool) -> bool:
        """True exactly once per standing spell, when its unexcused time reaches the limit;
        ``idle`` (:attr:`idle`) says whether this step counted."""
        dt = 0.0 if self._last_s is None else t - self._last_s
        self._last_s = t
        self.idle = standing and not excused
        if not standing:
            self.idle_s, self._fired = 0.0, False
            return False
        if self.idle:
            self.idle_s += dt
        if not self._fired and self.idle_s >= self.limit_s - 1e-6:
            self._fired = True
            return True
        return False


class SafetyDriver:
    """When to intervene (off the road, off the route, stuck) and where to put the car back.

    ``settings``: the drive settings (``off_route_m``, ``off_route_min_s``, ``stuck_s``);
    ``human``: the human's log of the chapter (``x_m``, ``y_m``, ``speed_mps``,
    ``steering_deg``); ``cursor``: the drive's progress along the human's path."""

    def __init__(self, settings: Any, human: pd.DataFrame, cursor: PathCursor) -> None:
        self.settings = settings
        self.human = human
        self.human_xy = human[["x_m", "y_m"]].to_numpy()
        self.cursor = cursor
        self._new_counters()

    def _new_counters(self) -> None:
        self.off_route = EpisodeCounter(self.settings.off_route_min_s)
        self.stuck = StuckTimer(self.settings.stuck_s)

    def check(
        self, t: float, *, off_road: bool, route_offset_m: float, standing: bool, excused: bool
    ) -> str:
        """The reason to intervene now ("off_road", "off_route", "stuck") or "".

        ``off_road``: the car has been off the drivable area for the configured time (the
        off-road detector fired); ``route_offset_m``: its distance from the route's lanes;
        ``standing``: it stands (below ``stuck_speed_mps``); ``excused``: a red light or a road
        user ahead gives it a reason to."""
        off_route = self.off_route.update(route_offset_m > self.settings.off_route_m, t)
        stuck = self.stuck.update(t, standing=standing, excused=excused)
        return "off_road" if off_road else "off_route" if off_route else "stuck" if stuck else ""

    def reset(self) -> VehicleState:
        """The car back on the human's path where it had got to (the counters start again)."""
        self._new_counters()
        x, y, heading = self.cursor.pose_at(self.cursor.s_m)
        nearest = int(np.argmin(np.hypot(self.human_xy[:, 0] - x, self.human_xy[:, 1] - y)))
        human = self.human.iloc[nearest]
        speed = max(float(human.speed_mps), RESTART_SPEED_MPS)
        return VehicleState(x, y, heading, speed, float(human.steering_deg))
