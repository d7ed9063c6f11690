"""CAN bus of the embedded world: steering-wheel angle and speed.

The steering-wheel angle is derived from the curvature of the smoothed
driven path (``semdrive.world.path``): a kinematic bicycle model gives
the road-wheel angle ``delta = atan(wheelbase * curvature)`` and the steering
ratio turns it into a steering-wheel angle. The driver turns the wheel *before* the car
follows, so the wheel angle leads the path curvature by ``lag_s``.
Sign convention: degrees, positive = counter-clockwise = to the left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CanConfig:
    wheelbase_m: float = 2.7
    steering_ratio: float = 15.0
    lag_s: float = 0.15
    steering_noise_deg: float = 0.8
    speed_noise_kmh: float = 0.15


def wheel_deg_for_curvature(
    curvature_1pm: float | np.ndarray, wheelbase_m: float, steering_ratio: float
) -> np.ndarray:
    """The kinematic bicycle model: the steering-wheel angle (deg, + = left) whose road-wheel
    angle ``atan(wheelbase * curvature)`` drives the curvature (1/m, + = left). The one
    definition of the car's geometry; the closed loop's vehicle uses it and its inverse."""
    road_wheel_rad = np.arctan(wheelbase_m * np.asarray(curvature_1pm, dtype=float))
    return np.degrees(road_wheel_rad) * steering_ratio


def curvature_for_wheel_deg(
    steering_wheel_deg: float | np.ndarray, wheelbase_m: float, steering_ratio: float
) -> np.ndarray:
    """The inverse of :func:`wheel_deg_for_curvature`."""
    road_wheel_rad = np.radians(np.asarray(steering_wheel_deg, dtype=float) / steering_ratio)
    return np.tan(road_wheel_rad) / wheelbase_m


def steering_wheel_angle_deg(
    curvature_1pm: np.ndarray, cfg: CanConfig, rate_hz: float, rng: np.random.Generator
) -> np.ndarray:
    """Steering-wheel angle (deg, + = left) that produces the given path curvature."""
    wheel_deg = wheel_deg_for_curvature(curvature_1pm, cfg.wheelbase_m, cfg.steering_ratio)
    lead = round(cfg.lag_s * rate_hz)
    if lead > 0 and len(wheel_deg) > lead:
        wheel_deg = np.concatenate([wheel_deg[lead:], np.repeat(wheel_deg[-1], lead)])
    return steering_reading_deg(wheel_deg, cfg, rng)


def steering_reading_deg(
    wheel_deg: np.ndarray, cfg: CanConfig, rng: np.random.Generator
) -> np.ndarray:
    """What the CAN bus reads of the steering-wheel angles the driver holds: the angle with
    the sensor's noise."""
    wheel_deg = np.asarray(wheel_deg, dtype=float)
    return wheel_deg + rng.normal(0.0, cfg.steering_noise_deg, size=wheel_deg.shape)


def can_speed_kmh(speed_mps: np.ndarray, cfg: CanConfig, rng: np.random.Generator) -> np.ndarray:
    """Wheel-speed reading in km/h with a little sensor noise, never negative."""
    speed = np.asarray(speed_mps, dtype=float) * 3.6
    noisy = speed + rng.normal(0.0, cfg.speed_noise_kmh, size=speed.shape)
    return np.where(speed > 0.0, np.maximum(noisy, 0.0), 0.0)
