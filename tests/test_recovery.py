"""Recovery streams (semdrive.world.recovery) on paths made here: the noise pushes the car off
the path within bounds, the labels steer it back, and only training chapters are re-driven."""

from __future__ import annotations

import numpy as np
import pytest

from semdrive.dataset.datamodule import recorded_route
from semdrive.perception.segmentation import split_routes
from semdrive.sensors.can import CanConfig, wheel_deg_for_curvature
from semdrive.world.path import smooth_path
from semdrive.world.recovery import RecoverySettings, drive_chapter
from semdrive.world.simulate import RouteRandomness

RATE_HZ = 10.0


def route_path(
    seconds: float = 200.0, speed_mps: float = 10.0, stop_s: tuple[float, float] = (0.0, 0.0)
):
    """A straight road, a 90 deg left turn of 20 m radius and a long right bend, driven at
    ``speed_mps`` but standing from ``stop_s[0]`` for ``stop_s[1]`` seconds; (path, speeds)."""
    n = int(seconds * RATE_HZ)
    time_s = np.arange(n) / RATE_HZ
    speed = np.where((time_s >= stop_s[0]) & (time_s < stop_s[0] + stop_s[1]), 0.0, speed_mps)
    s = np.concatenate([[0.0], np.cumsum(speed[:-1]) / RATE_HZ])
    grid = np.linspace(0.0, s[-1] + 10.0, 100_000)
    curvature = np.where((grid > 300) & (grid < 300 + np.pi / 2 * 20), 1 / 20, 0.0)
    curvature += np.where((grid > 800) & (grid < 1200), -1 / 200, 0.0)
    heading = np.concatenate([[0.0], np.cumsum(curvature[:-1] * np.diff(grid))])
    x = np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * np.diff(grid))])
    y = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * np.diff(grid))])
    path = smooth_path(np.interp(s, grid, x), np.interp(s, grid, y), np.interp(s, grid, heading),
                       RATE_HZ)  # fmt: skip
    return path, speed


def test_without_noise_the_stream_is_the_human_drive() -> None:
    path, speed = route_path()
    settings = RecoverySettings(wheel_noise_deg=0.0)
    can = CanConfig()
    rows = np.arange(len(speed))
    drive = drive_chapter(path, rows, speed, RATE_HZ, settings, can, np.random.default_rng(0))
    # within a few cm, but for the onset of the 20 m turn, where the wheel's lag shows
    assert np.percentile(np.abs(drive.offset_m), 95) < 0.05 and np.abs(drive.offset_m).max() < 0.4
    lead = round(can.lag_s * RATE_HZ)
    human = wheel_deg_for_curvature(path.curvature_1pm, can.wheelbase_m, can.steering_ratio)
    gap = np.abs(drive.command_wheel_deg[:-lead] - human[lead:])
    assert np.percentile(gap, 95) < 2.0  # wheel degrees: the label is the human's command


def test_noise_pushes_the_car_off_the_path_and_the_labels_steer_it_back() -> None:
    path, speed = route_path()
    settings, can = RecoverySettings(), CanConfig()
    rows = np.arange(len(speed))
    drive = drive_chapter(path, rows, speed, RATE_HZ, settings, can, np.random.default_rng(1))
    offset = np.abs(drive.offset_m)
    assert 1.0 < offset.max() < 2.3  # "lateral offsets up to about 1.8 m"
    assert np.percentile(np.degrees(np.abs(drive.heading_error_rad)), 95) < 8.0
    lead = round(can.lag_s * RATE_HZ)
    human = wheel_deg_for_curvature(path.curvature_1pm, can.wheelbase_m, can.steering_ratio)
    correction = drive.command_wheel_deg[:-lead] - human[lead:]
    # left of the path (offset > 0) the label turns right (negative), and the reverse
    assert np.corrcoef(drive.offset_m[:-lead], correction)[0, 1] < -0.5
    figures = drive.figures()
    assert figures["offset_m_max"] == pytest.approx(offset.max(), abs=0.01)


def test_a_long_stand_at_a_light_does_not_lose_the_path() -> None:
    # 20 s standing (200 frames at one place) just before the 90 deg turn, then on
    path, speed = route_path(seconds=260.0, stop_s=(28.0, 20.0))
    rows = np.arange(len(speed))
    drive = drive_chapter(
        path, rows, speed, RATE_HZ, RecoverySettings(), CanConfig(), np.random.default_rng(1)
    )
    assert np.abs(drive.offset_m).max() < 2.3
    gap = np.hypot(drive.x - path.x, drive.y - path.y)  # the same frame's human pose
    assert gap.max() < 2.5


def test_only_training_chapters_are_redriven_every_nth() -> None:
    splits = {"val": ["r:1"], "test": ["held"]}
    assert RecoverySettings(chapters_every=1).chapters("r", [0, 1, 2, 3], splits) == [0, 2, 3]
    assert RecoverySettings(chapters_every=2).chapters("r", [3, 2, 1, 0], splits) == [0, 3]
    assert RecoverySettings().chapters("held", [0, 1], splits) == []


def test_settings_come_from_the_world_config_strictly() -> None:
    assert RecoverySettings.from_config(None) is None
    assert RecoverySettings.from_config({"chapters_every": 3}).chapters_every == 3
    with pytest.raises(ValueError, match=r"world\.recovery: unknown key .wheel_noise."):
        RecoverySettings.from_config({"wheel_noise": 10})
    with pytest.raises(ValueError, match="chapters_every must be >= 1"):
        RecoverySettings.from_config({"chapters_every": 0})


def test_recovery_streams_never_change_the_recorded_routes_randomness() -> None:
    """The route's sensor, render and lighting streams are those it had without recovery."""
    streams = RouteRandomness.for_route(7, 3)
    before = [np.random.default_rng(s) for s in np.random.SeedSequence([7, 3]).spawn(3)]
    for now, then in zip((streams.sensor, streams.render, streams.lighting), before, strict=True):
        assert now.random() == then.random()


def test_recovery_routes_only_train() -> None:
    routes = ["a_00", "a_00_recovery", "a_01", "a_01_recovery", "a_02", "a_03"]
    split = split_routes(routes)
    assert split.test == ("a_03",) and split.val == ("a_02",)
    assert "a_01_recovery" in split.train
    assert split_routes(["a_00", "a_00_recovery", "a_01"]).test == ("a_01",)
    assert recorded_route({"__key__": "a_00-0-00012"})
    assert not recorded_route({"__key__": "a_00_recovery-0-00012"})
