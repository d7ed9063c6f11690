"""Human driving of the embedded world: the ego's curve-speed plan, the driver profiles, the
junction ground truth by geometry, and the plausibility checks against human limits."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from semdrive.world.ego_speed import (
    CurveSpeedPlan,
    DriverCurveSpeed,
    HumanDriving,
    LateralBudget,
    RouteGeometry,
    driver_profiles,
)
from semdrive.world.ground_truth import junction_ways
from semdrive.world.plausibility import human_checks
from test_roadmap import OsmBuilder


def _straight_arc_straight(radius_m: float) -> RouteGeometry:
    """200 m east, a 90 degree left arc of ``radius_m``, 200 m north (0.1 m points)."""
    first = np.column_stack([np.arange(0.0, 200.0, 0.1), np.zeros(2000)])
    angle = np.linspace(0.0, np.pi / 2, max(int(radius_m * np.pi / 2 / 0.1), 10))
    arc = np.column_stack([200 + radius_m * np.sin(angle), radius_m * (1 - np.cos(angle))])
    last = np.column_stack([np.full(2000, 200 + radius_m), radius_m + np.arange(0.1, 200.1, 0.1)])
    xy = np.vstack([first, arc, last])
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    return RouteGeometry(("a",), xy[:, 0], xy[:, 1], np.zeros(1), length)


@pytest.mark.parametrize("radius_m", [10.0, 60.0])
def test_plan_keeps_the_turn_within_the_lateral_budget(radius_m: float) -> None:
    human = HumanDriving()
    driver = DriverCurveSpeed(lateral_accel_mps2=2.3, curve_decel_mps2=2.0)
    plan = CurveSpeedPlan(_straight_arc_straight(radius_m), driver, human)
    in_arc = (plan.s_m > 205) & (plan.s_m < 200 + radius_m * np.pi / 2 - 5)
    v_arc = plan.cap_mps[in_arc].min()
    # within the 0.5 m/s speed grid of the steady-state speed sqrt(a(v) R)
    budget = human.lateral_budget.at(2.3, v_arc)
    assert v_arc == pytest.approx(math.sqrt(budget * radius_m), abs=0.6)
    assert v_arc**2 / radius_m <= 2.3 + 1e-9
    assert plan.cap_mps[plan.s_m < 150].min() > 60  # no limit on the straight far before
    # braking before the turn at the driver's curve deceleration
    before = plan.allowed_mps(200.0 - 50.0)
    assert before == pytest.approx(math.sqrt(v_arc**2 + 2 * 2.0 * 50.0), rel=0.1)
    assert plan.allowed_mps(0.0) > before


def test_a_sharp_polyline_corner_is_taken_at_walking_pace() -> None:
    xy = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    geometry = RouteGeometry(("a",), xy[:, 0], xy[:, 1], np.zeros(1), 200.0)
    plan = CurveSpeedPlan(geometry, DriverCurveSpeed(2.3, 2.0), HumanDriving())
    assert 1.0 <= plan.cap_mps.min() <= 4.0  # a 90 degree corner: 4-14 km/h


def test_lateral_budget_falls_with_speed() -> None:
    budget = LateralBudget(full_below_mps=5, high_speed_mps=25, high_speed_factor=0.65)
    a = budget.at(2.0, np.array([0.0, 5.0, 15.0, 25.0, 40.0]))
    assert a.tolist() == pytest.approx([2.0, 2.0, 1.65, 1.3, 1.3])


def test_driver_profiles_are_checked() -> None:
    ok = {"sumo": {"speedFactor": 1.0}, "lateral_accel_mps2": 2.3, "curve_decel_mps2": 2.0}
    assert driver_profiles({"normal": ok})["normal"].curve.lateral_accel_mps2 == 2.3
    with pytest.raises(ValueError, match="missing"):
        driver_profiles({"normal": {"sumo": {}, "lateral_accel_mps2": 2.3}})
    with pytest.raises(ValueError, match="unknown"):
        driver_profiles({"normal": {**ok, "speedFactor": 1.0}})  # SUMO keys go under sumo:
    with pytest.raises(ValueError, match="no driver_profiles"):
        driver_profiles({})
    with pytest.raises(ValueError, match=r"human_driving: unknown key .paths."):
        HumanDriving.from_config({"paths": {}})


def test_junction_rows_take_the_way_under_them(tmp_path: Path) -> None:
    """Two short ways inside a junction: a row takes the way it is on, matching direction."""
    b = OsmBuilder()
    b.node(1, 0, 0).node(2, 50, 0).node(3, 56, 0).node(4, 100, 0).node(5, 53, 60)
    b.way(10, [1, 2], highway="secondary").way(11, [2, 3], highway="secondary")
    b.way(12, [3, 4], highway="secondary").way(13, [3, 5], highway="residential")
    road_map = b.load(tmp_path / "junction.osm")
    x = np.array([53.0, 54.5, 200.0])
    y = np.array([0.5, 8.0, 0.0])
    heading = np.array([0.0, math.atan2(60, -3), 0.0])  # east on way 11; north on way 13
    lat, lon = road_map.to_latlon(x, y)
    assert junction_ways(road_map, lat, lon, heading).tolist() == [11, 13, -1]


def _figures(lat_p99: float, lat_max: float, turn_s: float | None, tight: int = 0) -> dict:
    return {
        "lateral_accel_mps2": {"p99": lat_p99, "max": lat_max},
        "decel_p99_mps2": 2.0,
        "steering_deg_std": 70.0,
        "turns": {
            "median_duration_s": turn_s,
            "tight_count": tight,
            "tight_median_speed_kmh": 14.0 if tight else None,
        },
    }


LIMITS = {
    "lateral_accel_p99_mps2": 3.0,
    "lateral_accel_max_mps2": 5.0,
    "decel_p99_mps2": 3.5,
    "turn_median_duration_min_s": 2.5,
    "tight_turn_median_speed_max_kmh": 18.0,
    "steering_std_deg": [55.0, 90.0],
    "red_light_crossings": 0,
}


def test_human_checks_name_what_fails() -> None:
    driving = {
        "all": _figures(2.5, 4.0, 3.0),
        "helsinki": _figures(2.6, 4.0, 3.1, tight=3),
        "helsinki/sporty": _figures(3.2, 6.0, 2.0),  # per profile: accelerations only
        "countryside": _figures(2.0, 3.0, None),  # no turns at all: the turn check fails
    }
    checks = human_checks(driving, red_lights=0, limits=LIMITS)
    failed = {(c["check"], c["scope"]) for c in checks if not c["pass"]}
    assert failed == {
        ("lateral_accel_p99_mps2", "helsinki/sporty"),
        ("lateral_accel_max_mps2", "helsinki/sporty"),
        ("turn_median_duration_s", "countryside"),
    }
    names = {(c["check"], c["scope"]) for c in checks}
    assert ("tight_turn_median_speed_kmh", "helsinki") in names
    assert ("tight_turn_median_speed_kmh", "countryside") not in names  # none to check
    assert ("turn_median_duration_s", "helsinki/sporty") not in names
    red = human_checks(driving, red_lights=1, limits=LIMITS)
    assert not next(c for c in red if c["check"] == "red_light_crossings")["pass"]
