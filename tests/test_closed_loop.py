"""The closed-loop harness's own logic: the human's route, progress along it, and the safety
driver's interventions (the vehicle model and the detectors: tests/test_driving.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from semdrive.driving.chapters import driven_edges
from semdrive.driving.drivers import CommandView, command_driver
from semdrive.driving.expert import ExpertDriver
from semdrive.driving.harness import DriveSettings
from semdrive.driving.interventions import (
    RESTART_SPEED_MPS,
    PathCursor,
    SafetyDriver,
    StuckTimer,
)
from semdrive.driving.route_view import GpsReceiver
from semdrive.driving.vehicle import VehicleConfig, VehicleState, step
from semdrive.world.state import AgentState


def _human(n: int = 200, speed_mps: float = 10.0) -> pd.DataFrame:
    """A human driving east along y = 0 at constant speed, 0.1 s per row."""
    x = np.arange(n) * speed_mps * 0.1
    return pd.DataFrame({"x_m": x, "y_m": np.zeros(n), "speed_mps": speed_mps, "steering_deg": 2.0})


def test_driven_edges_keeps_the_normal_edges_in_order_once_per_run() -> None:
    frames = ["a", "a", ":j_0", ":j_0", "b", "b", "nan", "c", "c", ":k", "a"]
    assert driven_edges(frames) == ("a", "b", "c", "a")


def test_path_cursor_follows_the_progress_and_the_distance() -> None:
    xy = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    cursor = PathCursor(xy)
    assert cursor.length_m == pytest.approx(200.0)
    assert cursor.locate(20.0, 3.0) == pytest.approx((20.0, 3.0))
    s, d = cursor.locate(60.0, -1.0)
    assert (s, d) == pytest.approx((60.0, 1.0))
    for x in range(70, 101, 10):  # step by step round the corner
        cursor.locate(float(x), 0.0)
    s, d = cursor.locate(101.0, 30.0)
    assert (s, d) == pytest.approx((130.0, 1.0))
    x, y, heading = cursor.pose_at(150.0)
    assert (x, y) == pytest.approx((100.0, 50.0))
    assert heading == pytest.approx(math.pi / 2)


def test_the_cursor_does_not_jump_to_a_later_pass_of_the_same_place() -> None:
    # out and back along the same street: at the start, the return leg is just as near
    xy = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 2.0], [0.0, 2.0]])
    cursor = PathCursor(xy, behind_m=10.0, ahead_m=20.0)
    s, _ = cursor.locate(5.0, 1.0)
    assert s == pytest.approx(5.0)


def test_an_intervention_puts_the_car_back_on_the_human_path() -> None:
    settings = DriveSettings(off_route_m=3.5, off_route_min_s=2.0, stuck_s=30.0)
    human = _human()
    cursor = PathCursor(human[["x_m", "y_m"]].to_numpy())
    safety = SafetyDriver(settings, human, cursor)
    reasons = []
    for k in range(40):  # the car drifts away from the route from t = 1 s on
        t = k * 0.1
        cursor.locate(50.0 + 10.0 * t, 0.0)
        offset = 0.0 if t < 1.0 else 5.0
        moving = {"standing": False, "excused": False}
        reasons.append(safety.check(t, off_road=False, route_offset_m=offset, **moving))
    fired = [i for i, r in enumerate(reasons) if r]
    assert fired == [30] and reasons[30] == "off_route"  # after 2 s off the route, once
    state = safety.reset()
    assert (state.x_m, state.y_m) == pytest.approx((cursor.s_m, 0.0))
    assert state.heading_rad == pytest.approx(0.0)
    assert state.speed_mps == pytest.approx(10.0) and state.steering_wheel_deg == 2.0
    # the counters start again: another 2 s off the route before the next intervention
    later = [safety.check(4.0 + 0.1 * k, off_road=False, route_offset_m=5.0, standing=False,
                          excused=False) for k in range(20)]  # fmt: skip
    assert not any(later)


def test_standing_with_nothing_ahead_is_stuck_off_road_is_at_once() -> None:
    settings = DriveSettings(stuck_s=3.0)
    human = _human(speed_mps=0.0)
    safety = SafetyDriver(settings, human, PathCursor(np.array([[0.0, 0.0], [10.0, 0.0]])))
    reasons = [safety.check(0.1 * k, off_road=False, route_offset_m=0.0, standing=True,
                            excused=False) for k in range(40)]  # fmt: skip
    assert reasons.index("stuck") == 30
    assert safety.reset().speed_mps == RESTART_SPEED_MPS  # a stopped human: walking pace
    assert safety.check(
        5.0, off_road=True, route_offset_m=0.0, standing=False, excused=False
    ) == "off_road"  # fmt: skip


def test_an_excuse_pauses_the_stuck_count_and_only_motion_restarts_it() -> None:
    timer = StuckTimer(limit_s=3.0)
    fired = []
    for k in range(80):  # 0-2 s clear, 2-6 s a leader passes (excused), then clear again
        t = 0.1 * k
        fired.append(timer.update(t, standing=True, excused=2.0 <= t < 6.0))
    # 2 s idle before the excuse, then 1 s more after it: stuck at t = 7 s, not at 3 s or 9 s
    assert [round(0.1 * k, 1) for k, f in enumerate(fired) if f] == [7.0]
    assert timer.update(8.0, standing=False, excused=False) is False and timer.idle_s == 0.0
    assert timer.update(8.1, standing=True, excused=False) is False  # a new spell from zero


def test_drive_settings_read_the_config_and_the_vehicle() -> None:
    settings = DriveSettings.from_config(
        {"time_allowance": 1.5, "vehicle": {"wheelbase_m": 3.0}, "workers": 2}
    )
    assert settings.time_allowance == 1.5 and settings.vehicle.wheelbase_m == 3.0


def test_the_gps_receiver_holds_each_fix_until_the_next_one() -> None:
    error = np.tile([[2.0, -1.0]], (30, 1))
    new_fix = np.zeros(30, dtype=bool)
    new_fix[[0, 10, 20]] = True  # 1 Hz
    receiver = GpsReceiver(error, new_fix, lambda x, y: (x, y, 60.0 + y, 25.0 + x))
    first = receiver.read(0, 0.0, 0.0)
    assert first.new and (first.x_m, first.y_m) == (2.0, -1.0)
    held = receiver.read(4, 5.0, 0.0)  # the car moved, the fix did not
    assert not held.new and (held.x_m, held.y_m) == (2.0, -1.0)
    # read every other row: a fix that arrived on a row not read is not missed
    fresh = receiver.read(12, 12.0, 0.0)
    assert fresh.new and fresh.x_m == 14.0
    receiver.reset()
    assert receiver.read(13, 13.0, 0.0).new  # after an intervention: a new fix at once


def test_command_drivers_see_only_their_place_along_the_route(tmp_path: Path) -> None:
    human_s = np.array([0.0, 10.0, 20.0])
    human = {"steering_deg": np.array([0.0, 90.0, -30.0]),
             "speed_kmh": np.array([0.0, 36.0, 18.0])}  # fmt: skip
    cursor = PathCursor(np.c_[human_s, np.zeros(3)])
    cursor.locate(15.0, 0.4)

    def command(driver: object) -> tuple[float, float]:
        state = VehicleState(15.0, 0.4, 0.0, 5.0, 0.0)
        view = CommandView(0.0, 0.1, state, cursor, human_s, human, {}, (None, None), 13.9, 4.5)
        return driver.command(view)

    assert command(command_driver("stand_still", None)) == (0.0, 0.0)
    # halfway between the human's rows at 10 and 20 m
    assert command(command_driver("blind_replay", None)) == pytest.approx((30.0, 27.0))
    clusters = tmp_path / "drivelet_clusters.json"
    clusters.write_text(json.dumps({"mean": [1.5, 31.0], "std": [1, 1], "centres": []}))
    constant = command_driver("constant", clusters)
    assert command(constant) == (1.5, 31.0) and constant.kind == "trivial"
    with pytest.raises(FileNotFoundError, match="clusters file"):
        command_driver("constant", tmp_path / "missing.json")
    with pytest.raises(ValueError, match="command drivers"):
        command_driver("parked", None)


def _expert_drive(path_xy: np.ndarray, steps: int, view_of=lambda t, state: {}) -> list:
    """The expert alone on a path (no simulator): its commands through the bicycle model."""
    vehicle = VehicleConfig()
    expert = ExpertDriver(vehicle)
    cursor = PathCursor(path_xy)
    x, y, heading = cursor.pose_at(0.0)
    state = VehicleState(x, y, heading, 8.0, 0.0)
    trace = []
    for k in range(steps):
        t = 0.1 * k
        s_m, offset = cursor.locate(state.x_m, state.y_m)
        extra = {"agents": {}, "next_signal": (None, None), **view_of(t, state)}
        view = CommandView(t, 0.1, state, cursor, np.zeros(1), {}, extra["agents"],
                           extra["next_signal"], 13.9, 4.5)  # fmt: skip
        steering, speed_kmh = expert.command(view)
        state = step(state, steering, speed_kmh / 3.6, 0.1, vehicle)
        trace.append((t, s_m, offset, state.speed_mps, state.steering_wheel_deg))
    return trace


def test_the_expert_keeps_to_the_lane_centre_through_a_right_angle_turn() -> None:
    arc = np.linspace(0.0, np.pi / 2, 40)
    path = np.vstack([np.c_[np.linspace(0, 80, 81), np.zeros(81)][:-1],
                      np.c_[80 + 12 * np.sin(arc), 12 - 12 * np.cos(arc)],
                      np.c_[np.full(60, 92.0), np.linspace(12, 100, 60)][1:]])  # fmt: skip
    trace = np.array(_expert_drive(path, 220))
    assert trace[:, 1].max() > 150.0  # through the turn and on
    before_end = trace[:, 1] < 180.0
    assert np.abs(trace[before_end, 2]).max() < 0.6  # never 0.6 m off the lane centre
    in_bend = (trace[:, 1] > 80) & (trace[:, 1] < 99)
    assert trace[in_bend, 3].max() ** 2 / 12.0 < 2.6  # lateral acceleration ~ within 2 m/s²
    assert trace[trace[:, 1] > 100, 3].max() > 12.0  # towards the limit (13.9 m/s) after it


def test_the_expert_stops_at_a_red_light_and_behind_a_standing_car() -> None:
    path = np.c_[np.linspace(0, 300, 301), np.zeros(301)]
    red = _expert_drive(path, 300, lambda t, state: {"next_signal": (60.0 - state.x_m, "r")})
    assert red[-1][3] < 0.1 and 55.0 < red[-1][1] < 59.5  # stands before the line at 60 m
    parked = {"p": AgentState("car", 50.0, 0.3, 0.0, 4.5, 1.8, 1.5)}
    behind = _expert_drive(path, 300, lambda t, state: {"agents": parked})
    assert behind[-1][3] < 0.1 and 43.0 < behind[-1][1] < 46.0  # stands a gap behind it
