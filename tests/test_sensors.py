"""CAN, GPS and path geometry of the embedded world's sensors."""

from __future__ import annotations

import numpy as np
import pytest

from semdrive.sensors.can import CanConfig, can_speed_kmh, steering_wheel_angle_deg
from semdrive.sensors.gps import GpsConfig, simulate_gps
from semdrive.world.ground_truth import distance_ahead_m
from semdrive.world.path import PathSmoothing, curve_curvature, smooth_path


def _circle(radius_m: float, clockwise: bool, n: int = 800) -> tuple[np.ndarray, np.ndarray]:
    angle = np.linspace(0.0, np.pi, n)  # starts heading east at the origin
    return radius_m * np.sin(angle), radius_m * (1 - np.cos(angle)) * (-1 if clockwise else 1)


@pytest.mark.parametrize("clockwise", [False, True])
def test_curvature_and_steering_sign_of_a_known_circle(clockwise: bool) -> None:
    x, y = _circle(50.0, clockwise)
    path = smooth_path(x, y, np.zeros_like(x), rate_hz=10.0)
    inner = path.curvature_1pm[100:-100]
    sign = -1 if clockwise else 1
    assert np.allclose(inner, sign / 50.0, rtol=0.02)
    cfg = CanConfig(steering_noise_deg=0.0)
    wheel = steering_wheel_angle_deg(inner, cfg, 10.0, np.random.default_rng(0))
    expected = np.degrees(np.arctan(cfg.wheelbase_m / 50.0)) * cfg.steering_ratio
    assert np.allclose(wheel, sign * expected, rtol=0.02)  # + = left, about 46 deg


def test_polyline_kinks_are_smoothed_and_stops_do_not_divide_by_zero() -> None:
    # a straight road with a 10 degree kink at x = 100, and a 6 s stop before it
    x = np.concatenate([np.linspace(0, 100, 200), np.full(60, 100.0), 100 + np.arange(1, 200)])
    y = np.concatenate([np.zeros(260), np.arange(1, 200) * np.tan(np.radians(10))])
    path = smooth_path(x, y, np.zeros_like(x), rate_hz=10.0)
    assert np.isfinite(path.curvature_1pm).all()
    assert np.abs(path.curvature_1pm).max() < 0.1  # a kink is not an infinite curvature
    assert path.heading_rad[-1] == pytest.approx(np.radians(10), abs=1e-3)
    assert np.ptp(path.curvature_1pm[220:240]) == 0  # held while stopped
    assert np.ptp(path.x[220:240]) == 0


def test_driven_path_smoothing_grows_with_speed_and_matches_the_planner() -> None:
    """A 90 degree corner: the faster the car, the wider the driven curve; the planner's
    curvature of the same corner at the same speed (``curve_curvature``) bounds the driven one."""
    leg = np.arange(0.0, 60.0, 0.01)
    corner_x = np.concatenate([leg, np.full(leg.size, 60.0)])
    corner_y = np.concatenate([np.zeros(leg.size), leg])
    smoothing = PathSmoothing(smoothing_s=0.35, min_smoothing_m=3.0)
    peaks = {}
    for speed in (3.0, 10.0):
        s = np.arange(0.0, 119.0, speed / 10.0)  # positions at 10 Hz
        x, y = (
            np.interp(s, np.arange(corner_x.size) * 0.01, corner_x),
            np.interp(s, np.arange(corner_y.size) * 0.01, corner_y),
        )
        driven = smooth_path(x, y, np.zeros_like(x), rate_hz=10.0, smoothing=smoothing)
        _, planned = curve_curvature(corner_x, corner_y, float(smoothing.sigma_m(speed)))
        peaks[speed] = driven.curvature_1pm.max()
        # the planner never sees less curvature than the car then drives (it plans safely)
        assert 0.75 * planned.max() < peaks[speed] <= 1.02 * planned.max()
        cut_m = np.hypot(driven.x - x, driven.y - y).max()  # a sharp corner is cut
        assert cut_m < 0.7 * smoothing.sigma_m(speed)
    assert peaks[10.0] < 0.8 * peaks[3.0]
    assert 1 / peaks[3.0] > 3.0  # even a sharp polyline corner is a drivable turn


def test_steering_leads_the_path_by_the_lag() -> None:
    curvature = np.zeros(100)
    curvature[50:] = 0.02
    cfg = CanConfig(lag_s=0.3, steering_noise_deg=0.0)
    wheel = steering_wheel_angle_deg(curvature, cfg, 10.0, np.random.default_rng(0))
    assert wheel[46] == 0 and wheel[47] > 0  # the wheel turns 3 rows before the path does


def test_can_speed_is_km_per_hour_and_never_negative() -> None:
    speed = can_speed_kmh(np.array([0.0, 0.0, 10.0]), CanConfig(), np.random.default_rng(0))
    assert speed[0] == speed[1] == 0.0
    assert speed[2] == pytest.approx(36.0, abs=1.0)


def test_gps_holds_fixes_at_one_hertz_with_the_configured_error() -> None:
    time_s = np.arange(0, 1800, 0.1)
    lat = np.full_like(time_s, 60.17)
    lon = 24.94 + time_s * 1e-6
    cfg = GpsConfig(noise_m=3.0, drift_m=2.0, outlier_rate=0.02, outlier_m=30.0)
    gps = simulate_gps(time_s, lat, lon, cfg, np.random.default_rng(1))
    assert gps.is_fix.sum() == 1800
    assert (np.diff(gps.latitude[:10]) == 0).all()  # held between fixes
    error_at_fix = gps.error_m[gps.is_fix & ~gps.is_outlier]
    expected = np.hypot(3.0, 2.0) * np.sqrt(np.pi / 2)  # mean of a 2-D Rayleigh
    assert np.mean(error_at_fix) == pytest.approx(expected, rel=0.25)
    assert 0.005 < gps.is_outlier[gps.is_fix].mean() < 0.04
    assert (gps.precision_m[gps.is_outlier] == 30.0).all()
    again = simulate_gps(time_s, lat, lon, cfg, np.random.default_rng(1))
    assert np.array_equal(again.latitude, gps.latitude)  # seeded


def test_distance_ahead_is_capped_and_nan_after_the_last_event() -> None:
    s = np.array([0.0, 10.0, 100.0, 300.0, 310.0])
    ahead = distance_ahead_m(s, np.array([20.0, 305.0]))
    assert ahead[:4].tolist() == [20.0, 10.0, 205.0, 5.0]
    assert np.isnan(ahead[4])  # nothing ahead any more
    assert np.isnan(distance_ahead_m(np.array([0.0]), np.array([260.0]))[0])  # over the cap


def _osm(tmp_path, nodes: dict[int, tuple[float, float, dict]], ways: list[tuple[list[int], dict]]):
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6">']
    for node_id, (lat, lon, tags) in nodes.items():
        inner = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        lines.append(f'<node id="{node_id}" version="1" lat="{lat}" lon="{lon}">{inner}</node>')
    for way_id, (refs, tags) in enumerate(ways, start=1):
        body = "".join(f'<nd ref="{r}"/>' for r in refs)
        body += "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        lines.append(f'<way id="{way_id}" version="1">{body}</way>')
    path = tmp_path / "map.osm"
    path.write_text("\n".join([*lines, "</osm>"]))
    return path


def test_ground_truth_distances_along_the_driven_path(tmp_path) -> None:
    from semdrive.world.ground_truth import distances_along_path, read_point_features

    dlat = 1 / 111_320  # about one metre of latitude
    # a straight street north with a side street at 300 m (a T-junction), a crossing at
    # 100 m, a give-way sign on the side street, and a service road (not an intersection)
    nodes = {
        1: (60.0, 25.0, {}),
        2: (60.0 + 100 * dlat, 25.0, {"highway": "crossing"}),
        3: (60.0 + 300 * dlat, 25.0, {}),
        4: (60.0 + 600 * dlat, 25.0, {}),
        5: (60.0 + 300 * dlat, 25.002, {"highway": "give_way"}),
        6: (60.0 + 300 * dlat, 25.004, {}),
        7: (60.0 + 500 * dlat, 25.0, {}),
        8: (60.0 + 500 * dlat, 24.999, {}),
    }
    ways = [
        ([1, 2, 3, 7, 4], {"highway": "residential"}),
        ([3, 5, 6], {"highway": "residential"}),
        ([7, 8], {"highway": "service"}),
    ]
    features = read_point_features(_osm(tmp_path, nodes, ways))
    assert len(features.intersection) == 1  # node 3 only; the service road does not count
    assert len(features.crossing) == 1 and len(features.yield_sign) == 1
    s = np.arange(0.0, 600.0, 1.0)
    lat, lon = 60.0 + s * dlat, np.full_like(s, 25.0)
    ahead = distances_along_path(lat, lon, s, features)
    assert ahead["crossing"][0] == pytest.approx(100, abs=1.5)
    assert np.isnan(ahead["crossing"][150])  # passed, none ahead
    assert ahead["intersection"][60] == pytest.approx(240, abs=1.5)
    assert np.isnan(ahead["intersection"][0])  # 300 m: beyond the 250 m cap
    assert np.isnan(ahead["yield"]).all()  # the sign is on the side street, not on our path
