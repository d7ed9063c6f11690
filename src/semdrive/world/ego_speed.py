"""Human curve and turn speeds for the ego: a speed plan along its whole route.

SUMO drives an edge at its speed limit whatever its curvature, and through junctions at
netconvert's turn-speed limit (5.5 m/s² of lateral acceleration by default): 80 km/h curves of
radius 50 m flat out, and 90° junction turns at 25 km/h in a second. A human driver instead
keeps the lateral acceleration within a personal budget that shrinks with speed (naturalistic
driving studies: drivers accept about 2-3 m/s² at town speeds and markedly less at highway
speeds) and brakes gently before a curve.

So the ego's route is turned into one geometry, *junction-internal lanes included*
(:class:`RouteGeometry`), and the planner (:class:`CurveSpeedPlanner`) computes, for every
point of it, the fastest speed v whose lateral acceleration v²·κ stays within the driver's
budget a(v). κ is the curvature of the path the driver really drives at v: the lane path
smoothed as in :mod:`semdrive.world.path` (the sensors measure that same path), which is why
a kink in a lane polyline forces walking pace only when it is a real corner. A braking
envelope at the driver's curve deceleration turns these point limits into the speed allowed
now, which the simulator applies with ``vehicle.setMaxSpeed``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.ndimage import maximum_filter1d

from semdrive.config import known_values
from semdrive.world.path import RESAMPLE_STEP_M, PathSmoothing, curve_curvatures

SPEED_LEVELS_MPS = np.arange(1.0, 40.5, 0.5)  # candidate speeds of the plan
NO_SPEED_CAP_MPS = 70.0
# Each point's curvature is the largest within this distance: the driven path is not exactly
# the planned lane path (lane changes, which lane of a turn, a decelerating driver smooths a
# corner unevenly), and the plan must hold on the path that is driven.
CURVE_MARGIN_M = 3.0


@dataclass(frozen=True)
class LateralBudget:
    """Lateral acceleration a driver accepts: ``lateral_accel_mps2`` (the driver profile's)
    up to ``full_below_mps``, falling linearly to ``high_speed_factor`` of it at
    ``high_speed_mps`` and constant above."""

    full_below_mps: float = 5.0
    high_speed_mps: float = 25.0
    high_speed_factor: float = 0.65

    def at(self, lateral_accel_mps2: float, speed_mps: np.ndarray) -> np.ndarray:
        factor = np.interp(
            speed_mps, [self.full_below_mps, self.high_speed_mps], [1.0, self.high_speed_factor]
        )
        return lateral_accel_mps2 * factor


@dataclass(frozen=True)
class HumanDriving:
    """The ``human_driving:`` section of a world config (how every driver profile drives)."""

    path: PathSmoothing = field(default_factory=PathSmoothing)
    lateral_budget: LateralBudget = field(default_factory=LateralBudget)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> HumanDriving:
        cfg = known_values(cls, cfg, "world.human_driving")
        return cls(
            PathSmoothing(
                **known_values(PathSmoothing, cfg.get("path"), "world.human_driving.path")
            ),
            LateralBudget(
                **known_values(
                    LateralBudget, cfg.get("lateral_budget"), "world.human_driving.lateral_budget"
                )
            ),
        )


@dataclass(frozen=True)
class RouteGeometry:
    """The lane path of a route as one polyline, junction-internal lanes included.

    ``edge_start_m[k]`` is where route edge ``k`` begins on it. The pieces are joined by
    their directions (each piece's segments are appended where the last one ended), so the
    lateral offset between the lanes of consecutive pieces (a lane change) is not a bend.
    """

    edges: tuple[str, ...]
    x: np.ndarray
    y: np.ndarray
    edge_start_m: np.ndarray
    length_m: float


def _internal_chain(net: Any, connection: Any) -> list[list[tuple[float, float]]]:
    """Shapes of the junction-internal lanes a connection drives through (often one; split
    internal lanes have an internal junction between them)."""
    shapes = []
    via = connection.getViaLaneID()
    target = connection.getToLane().getID()
    while via and len(shapes) < 8:  # (a chain has one or two lanes; never loop)
        lane = net.getLane(via)
        shapes.append(lane.getShape())
        nxt = [c for c in lane.getOutgoing() if c.getToLane().getID() == target]
        nxt = nxt or lane.getOutgoing()
        via = nxt[0].getViaLaneID() if nxt else ""
    return shapes


def _connection(net: Any, from_edge: str, to_edge: str) -> tuple[Any, list] | None:
    """The car connection between two route edges with the shortest internal path (on a
    turn that is the inner lane, the tightest radius: the conservative choice), and the
    shapes of that path."""
    edge = net.getEdge(from_edge)
    best, best_len = None, math.inf
    for conn in edge.getOutgoing().get(net.getEdge(to_edge), []):
        if not (conn.getFromLane().allows("passenger") and conn.getToLane().allows("passenger")):
            continue
        chain = _internal_chain(net, conn)
        length = sum(float(np.hypot(*np.diff(np.asarray(c, float), axis=0).T).sum()) for c in chain)
        if length < best_len:
            best, best_len = (conn, chain), length
    return best


def route_geometry(net: Any, edges: Sequence[str]) -> RouteGeometry:
    """One polyline for a route on a sumolib net read with ``withInternal=True``."""
    steps: list[np.ndarray] = []
    starts: list[float] = []
    position = 0.0
    to_lane = None
    for k, eid in enumerate(edges):
        edge = net.getEdge(eid)
        found = _connection(net, eid, edges[k + 1]) if k + 1 < len(edges) else None
        conn, chain = found if found is not None else (None, [])
        lane = to_lane or (conn.getFromLane() if conn else None)
        if lane is None:
            lanes = [ln for ln in edge.getLanes() if ln.allows("passenger")] or edge.getLanes()
            lane = lanes[0]
        pieces = [lane.getShape()]
        if conn is not None:
            pieces += chain
            to_lane = conn.getToLane()
        else:
            to_lane = None
        starts.append(position)
        for shape in pieces:
            seg = np.diff(np.asarray(shape, dtype=float), axis=0)
            seg = seg[np.hypot(seg[:, 0], seg[:, 1]) > 1e-6]
            steps.append(seg)
            position += float(np.hypot(seg[:, 0], seg[:, 1]).sum())
    seg = np.concatenate(steps) if steps else np.zeros((0, 2))
    xy = np.vstack([np.zeros((1, 2)), np.cumsum(seg, axis=0)])
    return RouteGeometry(tuple(edges), xy[:, 0], xy[:, 1], np.asarray(starts), position)


@dataclass(frozen=True)
class DriverCurveSpeed:
    """What a driver profile adds to SUMO's vehicle type: its curve behaviour."""

    lateral_accel_mps2: float  # lateral-acceleration budget at low speed
    curve_decel_mps2: float  # braking into curves and turns


@dataclass(frozen=True)
class DriverProfile:
    """One ``driver_profiles.<name>`` entry: SUMO vType attributes (``sumo``: speedFactor,
    tau, accel, decel, sigma, minGap, ...) and the curve behaviour SUMO does not model."""

    sumo: dict[str, Any]
    curve: DriverCurveSpeed


def driver_profiles(cfg: Mapping[str, Any] | None) -> dict[str, DriverProfile]:
    """Parse the ``driver_profiles`` section (order kept: chapters cycle through it)."""
    profiles = {}
    for name, spec in dict(cfg or {}).items():
        spec = dict(spec)
        unknown = set(spec) - {"sumo", "lateral_accel_mps2", "curve_decel_mps2"}
        missing = {"sumo", "lateral_accel_mps2", "curve_decel_mps2"} - set(spec)
        if unknown or missing:
            raise ValueError(
                f"driver_profiles.{name}: unknown keys {sorted(unknown)}, missing {sorted(missing)}"
            )
        curve = DriverCurveSpeed(float(spec["lateral_accel_mps2"]), float(spec["curve_decel_mps2"]))
        if curve.lateral_accel_mps2 <= 0 or curve.curve_decel_mps2 <= 0:
            raise ValueError(f"driver_profiles.{name}: budgets must be > 0")
        profiles[str(name)] = DriverProfile(dict(spec["sumo"]), curve)
    if not profiles:
        raise ValueError("world config has no driver_profiles")
    return profiles


class CurveSpeedPlan:
    """Allowed speed along one route geometry for one driver (see the module docstring)."""

    def __init__(
        self,
        geometry: RouteGeometry,
        driver: DriverCurveSpeed,
        human: HumanDriving,
    ) -> None:
        self.geometry = geometry
        n = max(int(geometry.length_m / RESAMPLE_STEP_M) + 1, 1)
        ok = np.ones((len(SPEED_LEVELS_MPS), n), dtype=bool)
        budget = human.lateral_budget.at(driver.lateral_accel_mps2, SPEED_LEVELS_MPS)
        margin = round(CURVE_MARGIN_M / RESAMPLE_STEP_M)
        sigmas = [float(human.path.sigma_m(v)) for v in SPEED_LEVELS_MPS]
        _, kappas = curve_curvatures(geometry.x, geometry.y, sigmas)  # one resampling
        for i, (v, a) in enumerate(zip(SPEED_LEVELS_MPS, budget, strict=True)):
            kappa = kappas[i]
            kappa = maximum_filter1d(np.abs(kappa[:n]), 2 * margin + 1) if len(kappa) else kappa
            row = kappa * v * v <= a
            ok[i, : len(row)] = row
        # the fastest level such that it and every slower one keep within the budget
        good = np.logical_and.accumulate(ok, axis=0)
        count = good.sum(axis=0)
        cap = np.where(count > 0, SPEED_LEVELS_MPS[np.maximum(count - 1, 0)], SPEED_LEVELS_MPS[0])
        cap = np.where(count == len(SPEED_LEVELS_MPS), NO_SPEED_CAP_MPS, cap)
        self.s_m = np.arange(n) * RESAMPLE_STEP_M
        self.cap_mps = cap
        b = driver.curve_decel_mps2
        # braking envelope: v(s)^2 = min_{j >= s} cap_j^2 + 2 b (s_j - s)
        w = cap * cap + 2.0 * b * self.s_m
        self._suffix_min = np.minimum.accumulate(w[::-1])[::-1]
        self._brake = b

    def allowed_mps(self, rear_m: float) -> float:
        """Speed allowed for a car whose rear is at ``rear_m`` along the route (the whole car
        must keep within the budget, so the curve counts from its front to its rear)."""
        i = int(np.clip(rear_m / RESAMPLE_STEP_M, 0, len(self.s_m) - 1))
        value = self._suffix_min[i] - 2.0 * self._brake * self.s_m[i]
        return min(math.sqrt(max(value, 1.0)), NO_SPEED_CAP_MPS)
