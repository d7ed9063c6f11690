"""The closed-loop harness's own logic: the human's route, progress along it, and the safety
driver's interventions (the vehicle model and the detectors: tests/test_driving.py)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from semdrive.driving.chapters import driven_edges
from semdrive.driving.harness import DriveSettings
from semdrive.driving.interventions import RESTART_SPEED_MPS, PathCursor, SafetyDriver
from semdrive.driving.route_view import GpsReceiver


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
        reasons.append(safety.check(t, off_road=False, route_offset_m=offset, standing=False))
    fired = [i for i, r in enumerate(reasons) if r]
    assert fired == [30] and reasons[30] == "off_route"  # after 2 s off the route, once
    state = safety.reset()
    assert (state.x_m, state.y_m) == pytest.approx((cursor.s_m, 0.0))
    assert state.heading_rad == pytest.approx(0.0)
    assert state.speed_mps == pytest.approx(10.0) and state.steering_wheel_deg == 2.0
    # the counters start again: another 2 s off the route before the next intervention
    later = [safety.check(4.0 + 0.1 * k, off_road=False, route_offset_m=5.0, standing=False)
             for k in range(20)]  # fmt: skip
    assert not any(later)


def test_standing_with_nothing_ahead_is_stuck_off_road_is_at_once() -> None:
    settings = DriveSettings(stuck_s=3.0)
    human = _human(speed_mps=0.0)
    safety = SafetyDriver(settings, human, PathCursor(np.array([[0.0, 0.0], [10.0, 0.0]])))
    reasons = [safety.check(0.1 * k, off_road=False, route_offset_m=0.0, standing=True)
               for k in range(40)]  # fmt: skip
    assert reasons.index("stuck") == 30
    assert safety.reset().speed_mps == RESTART_SPEED_MPS  # a stopped human: walking pace
    assert safety.check(5.0, off_road=True, route_offset_m=0.0, standing=False) == "off_road"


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
