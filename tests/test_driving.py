"""Tests of closed-loop driving: the vehicle model, the infraction detectors and the scores."""

from __future__ import annotations

import math
import os
import subprocess

import numpy as np
import pandas as pd
import pytest
import shapely

from semdrive.driving.infractions import (
    CollisionDetector,
    EpisodeCounter,
    LaneMap,
    RedLightDetector,
    footprint,
)
from semdrive.driving.scores import ScoreConfig, chapter_metrics, total_metrics
from semdrive.driving.vehicle import (
    VehicleConfig,
    VehicleState,
    curvature_of_steering,
    steering_for_curvature,
    step,
)
from semdrive.sensors.can import CanConfig, steering_wheel_angle_deg
from semdrive.world.network import sumo_binary, sumo_home
from semdrive.world.state import AgentState

CFG = VehicleConfig()


def _car(x: float, y: float, heading_rad: float = 0.0) -> AgentState:
    return AgentState("car", x, y, heading_rad, 4.5, 1.8, 1.5)


# --------------------------------------------------------------------------------------------
# vehicle model


def test_steering_and_curvature_match_the_can_bus() -> None:
    curvature = np.array([-0.1, -0.01, 0.0, 0.02, 0.15])
    can = CanConfig(lag_s=0.0, steering_noise_deg=0.0)
    recorded = steering_wheel_angle_deg(curvature, can, 10.0, np.random.default_rng(0))
    np.testing.assert_allclose(steering_for_curvature(curvature, CFG), recorded)
    np.testing.assert_allclose(curvature_of_steering(recorded, CFG), curvature, atol=1e-12)
    assert isinstance(curvature_of_steering(90.0, CFG), float)


def test_constant_steering_drives_the_bicycle_circle() -> None:
    wheel_deg, speed_mps, dt_s = 180.0, 8.0, 0.1
    radius_m = CFG.wheelbase_m / math.tan(math.radians(wheel_deg / CFG.steering_ratio))
    state = VehicleState(10.0, -5.0, 0.3, speed_mps, wheel_deg)
    centre = np.array([10.0 - radius_m * math.sin(0.3), -5.0 + radius_m * math.cos(0.3)])
    period_s = 2 * math.pi * radius_m / speed_mps
    n_steps = int(period_s // dt_s)
    radii = []
    for _ in range(n_steps):
        state = step(state, wheel_deg, speed_mps, dt_s, CFG)
        radii.append(math.hypot(state.x_m - centre[0], state.y_m - centre[1]))
    state = step(state, wheel_deg, speed_mps, period_s - n_steps * dt_s, CFG)
    assert math.hypot(state.x_m - 10.0, state.y_m + 5.0) < 0.03
    assert math.isclose(state.heading_rad, 0.3, abs_tol=1e-6)
    np.testing.assert_allclose(radii, radius_m, atol=1e-6)


def test_limits_of_acceleration_steering_and_speed() -> None:
    state = VehicleState(0.0, 0.0, 0.0, 10.0, 0.0)
    faster = step(state, 0.0, 30.0, 0.1, CFG)
    assert math.isclose(faster.speed_mps, 10.25) and math.isclose(faster.accel_mps2, 2.5)
    slower = step(state, 0.0, 0.0, 0.1, CFG)
    assert math.isclose(slower.speed_mps, 9.6) and math.isclose(slower.accel_mps2, -4.0)
    stopping = VehicleState(0.0, 0.0, 0.0, 0.2, 0.0)
    stopped = step(stopping, 0.0, -5.0, 0.1, CFG)
    assert stopped.speed_mps == 0.0 and math.isclose(stopped.accel_mps2, -2.0)
    assert stopped.x_m == pytest.approx(0.01)  # mean speed 0.1 m/s for 0.1 s
    turned = step(state, 900.0, 10.0, 0.1, CFG)
    assert math.isclose(turned.steering_wheel_deg, 40.0)
    for _ in range(30):
        turned = step(turned, 900.0, 10.0, 0.1, CFG)
    assert turned.steering_wheel_deg == CFG.max_steering_wheel_deg


def test_vehicle_config_refuses_a_misspelt_key() -> None:
    assert VehicleConfig.from_config(None) == CFG
    assert VehicleConfig.from_config({"wheelbase_m": 3}).wheelbase_m == 3.0
    with pytest.raises(ValueError, match="unknown"):
        VehicleConfig.from_config({"wheel_base": 3})


# --------------------------------------------------------------------------------------------
# collisions


def test_footprint_is_the_oriented_rectangle() -> None:
    box = footprint(5.0, 2.0, math.pi / 2, 4.0, 2.0)
    assert box.area == pytest.approx(8.0)
    np.testing.assert_allclose(box.bounds, (4.0, 0.0, 6.0, 4.0), atol=1e-12)


def test_collision_detector_counts_each_contact_once() -> None:
    detector = CollisionDetector()
    walker = AgentState("person", 2.3, 0.0, 0.0, 0.3, 0.3, 1.7)  # at the front bumper
    agents = {"overlap": _car(3.0, 0.5), "beside": _car(0.0, 3.0), "walker": walker}
    assert sorted(detector.update(0.0, 0.0, 0.0, agents, time_s=0.0)) == [
        ("overlap", "vehicle"),
        ("walker", "pedestrian"),
    ]
    for t in (0.1, 0.2, 0.3):
        assert detector.update(0.0, 0.0, 0.0, agents, time_s=t) == []
    apart = {"overlap": _car(30.0, 0.0)}
    assert detector.update(0.0, 0.0, 0.0, apart, time_s=1.0) == []
    assert detector.update(0.0, 0.0, 0.0, agents | {"walker": _car(60, 0)}, time_s=1.5) == []
    assert detector.update(0.0, 0.0, 0.0, apart, time_s=2.0) == []
    assert detector.update(0.0, 0.0, 0.0, agents | {"walker": _car(60, 0)}, time_s=3.5) == [
        ("overlap", "vehicle")
    ]
    # contacts someone else reports (SUMO) go through the same once-per-contact rule
    assert detector.reported(["ghost", "walker"], {"walker": walker}, time_s=4.0) == [
        ("ghost", "vehicle"),
        ("walker", "pedestrian"),
    ]
    assert detector.reported(["ghost"], {}, time_s=4.1) == []


# --------------------------------------------------------------------------------------------
# lanes and roads


@pytest.fixture(scope="module")
def lane_map(tmp_path_factory: pytest.TempPathFactory) -> LaneMap:
    """A T: a 200 m two-lane road west -> junction J, on to the east, and a right turn south."""
    tmp = tmp_path_factory.mktemp("net")
    (tmp / "t.nod.xml").write_text(
        '<nodes><node id="W" x="0" y="0"/><node id="J" x="200" y="0" type="priority"/>'
        '<node id="E" x="400" y="0"/><node id="S" x="200" y="-200"/></nodes>',
        encoding="utf-8",
    )
    (tmp / "t.edg.xml").write_text(
        '<edges><edge id="WJ" from="W" to="J" numLanes="2" speed="13.89"/>'
        '<edge id="JE" from="J" to="E" numLanes="2" speed="13.89"/>'
        '<edge id="JS" from="J" to="S" numLanes="1" speed="8.33"/></edges>',
        encoding="utf-8",
    )
    net_path = tmp / "t.net.xml"
    subprocess.run(
        [
            str(sumo_binary("netconvert")),
            "--node-files", str(tmp / "t.nod.xml"),
            "--edge-files", str(tmp / "t.edg.xml"),
            "--no-turnarounds", "true",
            "--output-file", str(net_path),
        ],
        check=True,
        capture_output=True,
        env=dict(os.environ, SUMO_HOME=str(sumo_home())),
        timeout=60,
    )  # fmt: skip
    return LaneMap.from_net(net_path)


def test_route_lanes_and_offsets(lane_map: LaneMap) -> None:
    route = lane_map.route_lanes(["WJ", "JS"])
    assert {"WJ_0", "WJ_1", "JS_0"} <= set(route.lane_ids)
    assert not any(lane.startswith("JE") for lane in route.lane_ids)
    outgoing = lane_map.net.getEdge("WJ").getOutgoing()
    turn = {c.getViaLaneID() for c in outgoing[lane_map.net.getEdge("JS")]}
    straight = {c.getViaLaneID() for c in outgoing[lane_map.net.getEdge("JE")]}
    assert turn and all(lane.startswith(":J") for lane in turn)
    assert turn <= set(route.lane_ids) and not straight & set(route.lane_ids)
    y0 = lane_map.net.getLane("WJ_0").getShape()[0][1]
    y_right = lane_map.net.getLane("WJ_1").getShape()[0][1]
    side = math.copysign(1.0, y0 - y_right)  # lane 0 lies away from lane 1 on this side
    assert route.offset_m(100.0, y0) == pytest.approx(0.0, abs=1e-9)
    assert route.offset_m(100.0, y0 + 1.5 * side) == pytest.approx(1.5)
    assert route.speed_limit_mps(100.0, y0) == pytest.approx(13.89)
    assert route.speed_limit_mps(198.0, -150.0) == pytest.approx(8.33, abs=0.01)
    assert not lane_map.off_road(100.0, y0)
    assert not lane_map.off_road(100.0, y0 + 1.5 * side)
    assert lane_map.off_road(100.0, y0 + 30.0 * side)
    assert lane_map.off_road(100.0, 30.0)
    # the straight-on edge is not on this route, yet still road
    assert route.offset_m(300.0, y0) > 3.0 and not lane_map.off_road(300.0, y0)


def test_junction_area_is_road(lane_map: LaneMap) -> None:
    junction = shapely.Polygon(lane_map.net.getNode("J").getShape())
    inside = junction.representative_point()
    assert not lane_map.off_road(inside.x, inside.y)
    # with a negative margin no lane is close enough: only the junction shape decides
    assert not lane_map.off_road(inside.x, inside.y, margin_m=-100.0)
    assert lane_map.off_road(100.0, 0.0, margin_m=-100.0)


# --------------------------------------------------------------------------------------------
# red lights and episodes


@pytest.mark.parametrize(
    ("sequence", "expected"),
    [
        ([("r", 8.0), ("r", 2.5), (None, None)], 1),
        ([("g", 8.0), ("g", 2.5), (None, None)], 0),
        ([("r", 40.0), (None, None)], 0),
        ([("r", 2.5), ("r", 2.0), ("r", 1.0)], 0),
    ],
)
def test_red_light_detector(sequence: list[tuple[str | None, float | None]], expected: int) -> None:
    detector = RedLightDetector()
    assert sum(detector.update(state, distance) for state, distance in sequence) == expected


def test_episode_counter_fires_once_per_episode() -> None:
    counter = EpisodeCounter(min_duration_s=0.5)
    times = np.round(np.arange(0.0, 3.0, 0.1), 1)
    active = [(0.2 <= t < 1.2) or (2.0 <= t < 2.3) or t >= 2.5 for t in times]
    fired = [t for t, a in zip(times, active, strict=True) if counter.update(a, float(t))]
    assert fired == [0.7]  # the 0.3 s episode is too short, the last one not yet long enough
    assert counter.active_s == pytest.approx(1.0 + 0.3 + 0.4)
    assert counter.update(True, 3.0)
    at_once = EpisodeCounter(0.0)
    assert at_once.update(True, 0.0) and not at_once.update(True, 0.1)


# --------------------------------------------------------------------------------------------
# scores


def _steps(
    route: str, chapter: int, duration_s: float, speed_mps: float, length_m: float
) -> pd.DataFrame:
    time_s = np.round(np.arange(0.0, duration_s + 0.05, 0.1), 1)
    n = len(time_s)
    return pd.DataFrame(
        {
            "route": route,
            "chapter": chapter,
            "time_s": time_s,
            "x_m": speed_mps * time_s,
            "y_m": 0.0,
            "heading_rad": 0.0,
            "speed_mps": speed_mps,
            "accel_mps2": 0.0,
            "curvature_1pm": 0.0,
            "route_progress_m": speed_mps * time_s,
            "route_length_m": length_m,
            "lane_offset_m": 0.0,
            "speed_limit_kmh": 50.0,
            "off_road": np.zeros(n, dtype=bool),
            "human_speed_kmh": speed_mps * 3.6 * 1.25,
        }
    )


def _events(rows: list[tuple[str, int, float, str]]) -> pd.DataFrame:
    return pd.DataFrame(
        [(r, c, t, 0.0, 0.0, kind, "") for r, c, t, kind in rows],
        columns=["route", "chapter", "time_s", "x_m", "y_m", "kind", "detail"],
    )


def test_chapter_metrics() -> None:
    steps = _steps("a", 0, 300.0, 10.0, 2000.0)
    steps.loc[steps["time_s"].between(100.0, 104.95), "off_road"] = True
    steps.loc[steps["time_s"] >= 200.0, "speed_mps"] = 16.0  # 57.6 km/h > 50 + 5
    steps.loc[steps["time_s"] == 150.0, "accel_mps2"] = 1.0
    steps["curvature_1pm"] = 0.01
    events = _events([("a", 0, 50.0, "intervention"), ("a", 0, 80.0, "intervention"),
                      ("a", 0, 90.0, "red_light"), ("a", 1, 90.0, "red_light")])  # fmt: skip
    m = chapter_metrics(steps, events, ScoreConfig())
    assert m["route_completion_pct"] == pytest.approx(25.0)  # 500 m before the first take-over
    assert m["progress_with_resets_pct"] == 100.0
    assert m["elapsed_s"] == pytest.approx(300.0)
    assert m["autonomy_pct"] == pytest.approx(96.0)
    assert m["interventions"] == 2 and m["red_lights"] == 1
    assert m["driving_score"] == pytest.approx(25.0 * 0.7 * 0.9**2)
    assert m["interventions_per_km"] == pytest.approx(2 / 3.6003, rel=1e-3)
    assert m["off_road_s"] == pytest.approx(5.0)
    assert m["speeding_pct"] == pytest.approx(100.0 * 1001 / 3001, rel=1e-3)
    assert m["jerk_p95_mps3"] == 0.0  # 2 of 3000 intervals jerk
    assert m["lateral_accel_p95_mps2"] == pytest.approx(2.56)
    assert m["distance_m"] == pytest.approx(10.0 * 200.0 + 16.0 * 100.0 + 0.3)
    assert m["speed_ratio"] == pytest.approx(m["mean_speed_kmh"] / m["human_mean_speed_kmh"])
    assert m["infractions_per_km"] == pytest.approx(1.0 / 3.6003, rel=1e-3)
    assert all(type(v) in (int, float) for v in m.values())


def test_total_metrics() -> None:
    steps = pd.concat([_steps("a", 0, 100.0, 10.0, 2000.0), _steps("b", 3, 100.0, 10.0, 800.0)])
    events = _events([("b", 3, 20.0, "collision_pedestrian"), ("b", 3, 30.0, "intervention")])
    result = total_metrics(
        steps, events, ScoreConfig.from_config({"penalties": {"red_light": 0.5}})
    )
    a, b = result["chapters"]["a:0"], result["chapters"]["b:3"]
    assert a["route_completion_pct"] == pytest.approx(50.0)
    assert b["route_completion_pct"] == pytest.approx(37.5)  # 300 m of 800 before the reset
    assert b["progress_with_resets_pct"] == 100.0
    assert b["driving_score"] == pytest.approx(37.5 * 0.5 * 0.9)
    total = result["total"]
    assert total["route_completion_pct"] == pytest.approx(43.75)
    assert total["driving_score"] == pytest.approx((50.0 + 37.5 * 0.5 * 0.9) / 2)
    assert total["elapsed_s"] == pytest.approx(200.0) and total["distance_m"] == pytest.approx(
        2000.0
    )
    assert total["autonomy_pct"] == pytest.approx(97.0)
    assert total["collisions_pedestrian"] == 1 and total["speed_ratio"] == pytest.approx(0.8)
    assert total["speed_ratio"] == pytest.approx(0.8)
    with pytest.raises(ValueError, match="unknown event kinds"):
        chapter_metrics(
            steps[steps["route"] == "a"], _events([("a", 0, 1.0, "crash")]), ScoreConfig()
        )


def test_idle_time_resets_lane_centre_rule_and_speed_at_the_same_place() -> None:
    steps = _steps("a", 0, 100.0, 10.0, 2000.0)
    steps["idle"] = steps["time_s"].between(10.0, 19.95)  # 10 s standing with nothing ahead
    steps["reset"] = steps["time_s"] == 50.0
    steps.loc[steps["time_s"] == 50.0, "accel_mps2"] = 30.0  # the reset's jump
    steps.loc[steps["time_s"] == 50.0, "curvature_1pm"] = 1.0
    steps.loc[steps["time_s"].between(30.0, 31.95), "lane_offset_m"] = 1.2  # one departure
    steps.loc[steps["time_s"].between(60.0, 60.95), "lane_offset_m"] = 0.8  # within 1 m
    steps["human_speed_here_kmh"] = 45.0  # the human's speed where the car is
    events = _events([("a", 0, 50.0, "intervention"), ("a", 0, 51.0, "sumo_collision_report")])
    m = chapter_metrics(steps, events, ScoreConfig())
    assert m["idle_s"] == pytest.approx(10.0)
    assert m["autonomy_pct"] == pytest.approx(100.0 * (1.0 - (6.0 + 10.0) / 100.0))
    assert m["lane_centre_departures"] == 1
    assert m["autonomy_lane_centre_pct"] == pytest.approx(100.0 * (1.0 - (6.0 + 10.0) / 100.0))
    assert m["jerk_p95_mps3"] == 0.0 and m["lateral_accel_p95_mps2"] == 0.0  # reset left out
    assert m["speed_ratio"] == pytest.approx(36.0 / 45.0)
    # SUMO's report is a diagnostic: counted, but not an infraction and not penalised
    assert m["sumo_collision_reports"] == 1 and m["collisions_vehicle"] == 0
    assert m["infractions_per_km"] == 0.0
    assert m["driving_score"] == pytest.approx(25.0 * 0.9)  # 500 m of 2000 before the reset
