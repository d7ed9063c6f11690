"""The expert: a rule-based driver with the world in full view, the closed loop's upper
reference for a model that drives by the same commands.

- Steering: pure pursuit (Coulter 1992) of the route's lane centre (the path the recorded car
  drove), from the rear axle, with a look-ahead that grows with speed.
- Speed: the Intelligent Driver Model (Treiber et al. 2000) towards a desired speed, the
  lower of the lane's limit and the speed that keeps the lateral acceleration of the sharpest
  bend ahead within a comfort bound. The leader is the nearest road user ahead in the car's
  lane (its speed from its last two positions); a red light, or an amber one the car can still
  stop for, is a standing leader at the stop line.

It commands this step's steering-wheel angle and speed (no horizon), which the harness applies
through the same bicycle model and limits as every driver's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from semdrive.driving.drivers import CommandView
from semdrive.driving.interventions import PathCursor
from semdrive.driving.vehicle import VehicleConfig, VehicleState, steering_for_curvature
from semdrive.world.state import AgentState


@dataclass(frozen=True)
class ExpertSettings:
    """Pure pursuit's look-ahead and the IDM's parameters (Treiber's urban values)."""

    lookahead_min_m: float = 4.0
    lookahead_s: float = 0.6  # look-ahead distance per m/s of speed
    lookahead_max_m: float = 20.0
    max_accel_mps2: float = 1.5
    comfort_decel_mps2: float = 2.0
    min_gap_m: float = 2.5
    time_headway_s: float = 1.2
    max_lateral_mps2: float = 2.0  # in bends
    bend_preview_s: float = 4.0  # how far ahead bends slow the car (at least 30 m)
    lane_half_width_m: float = 1.8  # a road user this close to the car's axis is in its lane
    sight_m: float = 60.0
    stop_line_margin_m: float = 1.0


@dataclass
class ExpertDriver:
    """The expert driver (see the module docstring); ``command`` is called once per step."""

    vehicle: VehicleConfig
    settings: ExpertSettings = field(default_factory=ExpertSettings)
    name: str = "expert"
    mode: str = "command"
    kind: str = "reference"
    experiment: str | None = None
    seed: int | None = None
    camera_keys: tuple[str, ...] = ()
    route_keys: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self._seen: dict[str, tuple[float, float, float]] = {}  # agent id -> (t, x, y)

    def reset(self) -> None:
        self._seen.clear()

    def command(self, view: CommandView) -> tuple[float, float]:
        """(steering-wheel deg, speed km/h) for this step."""
        state, path = view.state, view.path
        steering = self._pure_pursuit(state, path)
        desired = min(view.speed_limit_mps, self._bend_speed(state, path))
        gap, leader_mps = self._leader(view.t, state, view.agents, view.ego_length_m)
        distance, signal = view.next_signal
        if distance is not None and self._stops_for(signal, distance, state.speed_mps):
            stop_gap = distance - self.settings.stop_line_margin_m
            if gap is None or stop_gap < gap:
                gap, leader_mps = stop_gap, 0.0
        v = state.speed_mps
        speed = v + self._idm(v, desired, gap, leader_mps) * view.dt_s
        if v > desired:  # over a bend's or the limit's speed: brake along the planned profile
            speed = min(speed, v - self.settings.comfort_decel_mps2 * view.dt_s)
        return steering, max(0.0, speed) * 3.6

    # ---- steering ---------------------------------------------------------------------------

    def _pure_pursuit(self, state: VehicleState, path: PathCursor) -> float:
        s = self.settings
        c, n = math.cos(state.heading_rad), math.sin(state.heading_rad)
        rear_x = state.x_m - 0.5 * self.vehicle.wheelbase_m * c
        rear_y = state.y_m - 0.5 * self.vehicle.wheelbase_m * n
        ahead = min(max(s.lookahead_min_m, s.lookahead_s * state.speed_mps), s.lookahead_max_m)
        target_s = min(path.s_m + ahead, path.length_m)
        tx, ty, path_heading = path.pose_at(target_s)
        dx, dy = tx - rear_x, ty - rear_y
        distance = math.hypot(dx, dy)
        if distance < 0.5:  # at the path's end: hold its direction
            alpha = math.remainder(path_heading - state.heading_rad, math.tau)
            return float(steering_for_curvature(0.0 if abs(alpha) < 1e-3 else alpha / 5.0,
                                                self.vehicle))  # fmt: skip
        alpha = math.remainder(math.atan2(dy, dx) - state.heading_rad, math.tau)
        return float(steering_for_curvature(2.0 * math.sin(alpha) / distance, self.vehicle))

    # ---- speed ------------------------------------------------------------------------------

    def _bend_speed(self, state: VehicleState, path: PathCursor) -> float:
        """The highest speed at which every bend within the preview stays within the lateral
        bound, braking to it at the comfortable deceleration from here."""
        s = self.settings
        preview = max(30.0, s.bend_preview_s * state.speed_mps)
        end = min(path.s_m + preview, path.length_m)
        stations = np.minimum(np.arange(path.s_m, end + 2.5, 2.5), path.length_m)
        if stations.size < 3:
            return math.inf
        poses = np.array([path.pose_at(float(x))[2] for x in stations])
        curvature = np.abs(np.diff(np.unwrap(poses))) / 2.5
        curvature = np.maximum(curvature, 1e-4)
        bend_mps = np.sqrt(s.max_lateral_mps2 / curvature)
        to_go = stations[1:] - path.s_m
        # the speed now from which the bend's speed is reached with comfortable braking
        allowed = np.sqrt(bend_mps**2 + 2.0 * s.comfort_decel_mps2 * np.maximum(to_go - 5.0, 0.0))
        return float(allowed.min())

    def _leader(
        self,
        t: float,
        state: VehicleState,
        agents: Mapping[str, AgentState],
        ego_length_m: float,
    ) -> tuple[float | None, float]:
        """(bumper-to-bumper gap, speed along the car's heading) of the nearest road user in
        the car's lane ahead, or (None, 0)."""
        s = self.settings
        c, n = math.cos(state.heading_rad), math.sin(state.heading_rad)
        seen, best = {}, (None, 0.0)
        for aid, agent in agents.items():
            dx, dy = agent.x - state.x_m, agent.y - state.y_m
            along, across = dx * c + dy * n, -dx * n + dy * c
            last = self._seen.get(aid)
            speed = 0.0
            if last is not None and t > last[0]:
                speed = ((agent.x - last[1]) * c + (agent.y - last[2]) * n) / (t - last[0])
            seen[aid] = (t, agent.x, agent.y)
            half_width = s.lane_half_width_m + 0.5 * agent.width_m
            if 0.0 < along < s.sight_m and abs(across) < half_width:
                gap = along - 0.5 * (ego_length_m + agent.length_m)
                if best[0] is None or gap < best[0]:
                    best = (max(gap, 0.0), max(speed, 0.0))
        self._seen = seen
        return best

    def _stops_for(self, signal: str | None, distance_m: float, speed_mps: float) -> bool:
        """Red: stop. Amber: stop where the stop line can still be reached braking at the
        comfortable deceleration."""
        if signal == "r":
            return True
        if signal == "y":
            return speed_mps**2 / (2.0 * self.settings.comfort_decel_mps2) < distance_m
        return False

    def _idm(self, v: float, desired: float, gap: float | None, leader_mps: float) -> float:
        """The IDM's acceleration (m/s²)."""
        s = self.settings
        a, b = s.max_accel_mps2, s.comfort_decel_mps2
        free = 1.0 - (v / max(desired, 0.1)) ** 4
        if gap is None:
            return a * free
        closing = v * (v - leader_mps) / (2.0 * math.sqrt(a * b))
        wanted = s.min_gap_m + max(0.0, v * s.time_headway_s + closing)
        return a * (free - (wanted / max(gap, 0.1)) ** 2)
