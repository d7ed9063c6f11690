"""The ego's motion in closed loop: a kinematic bicycle model with human limits.

Every driver gives a steering-wheel angle and a speed for now (a model its predicted command at
t, not its t+1 s prediction, which would turn a second early); ``step`` moves the car toward
them within the limits of the wheel and of a human's acceleration. Steering and
curvature are related exactly as the recorded CAN data was made (``semdrive.sensors.can``,
without its noise and lag), so a model that reproduces the recorded angle drives the recorded
path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from semdrive.config import known_values
from semdrive.sensors.can import curvature_for_wheel_deg, wheel_deg_for_curvature

STRAIGHT_ARC_RAD = 1e-9  # below this heading change a step is integrated as a straight line


@dataclass(frozen=True)
class VehicleConfig:
    """Geometry of the ego and the limits a human driver keeps to."""

    wheelbase_m: float = 2.7
    steering_ratio: float = 15.0
    max_accel_mps2: float = 2.5
    max_decel_mps2: float = 4.0
    max_steering_rate_deg_s: float = 400.0  # of the steering wheel
    max_steering_wheel_deg: float = 540.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> VehicleConfig:
        """From a config mapping (None: the defaults); unknown keys are an error, not ignored,
        so a misspelt limit cannot silently fall back to its default."""
        values = known_values(cls, cfg, "drive.vehicle")
        return cls(**{k: float(v) for k, v in values.items()})


@dataclass(frozen=True)
class VehicleState:
    """Pose (centre of the car, net coordinates), speed and steering of the ego."""

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    steering_wheel_deg: float
    accel_mps2: float = 0.0


def curvature_of_steering(
    steering_wheel_deg: float | np.ndarray, cfg: VehicleConfig
) -> float | np.ndarray:
    """Path curvature (1/m, + = left) of a steering-wheel angle (``sensors.can``'s model)."""
    curvature = curvature_for_wheel_deg(steering_wheel_deg, cfg.wheelbase_m, cfg.steering_ratio)
    return float(curvature) if np.ndim(curvature) == 0 else curvature


def steering_for_curvature(
    curvature_1pm: float | np.ndarray, cfg: VehicleConfig
) -> float | np.ndarray:
    """Steering-wheel angle (deg, + = left) that drives the given curvature, as ``sensors.can``
    derives the recorded angle from the recorded path."""
    wheel_deg = wheel_deg_for_curvature(curvature_1pm, cfg.wheelbase_m, cfg.steering_ratio)
    return float(wheel_deg) if np.ndim(wheel_deg) == 0 else wheel_deg


def step(
    state: VehicleState,
    steering_target_deg: float,
    speed_target_mps: float,
    dt_s: float,
    cfg: VehicleConfig,
) -> VehicleState:
    """The state ``dt_s`` later, with the wheel and the speed moved toward their targets.

    The wheel turns at most ``max_steering_rate_deg_s`` and stays within its lock; the
    acceleration stays within the human limits and the car never rolls backwards. The pose
    follows the arc of the new curvature at the step's mean speed, which is exact for a
    constant wheel angle and constant acceleration (a circle stays a circle at any step size).
    """
    if dt_s <= 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    max_turn_deg = cfg.max_steering_rate_deg_s * dt_s
    wheel_deg = state.steering_wheel_deg + float(
        np.clip(steering_target_deg - state.steering_wheel_deg, -max_turn_deg, max_turn_deg)
    )
    wheel_deg = float(np.clip(wheel_deg, -cfg.max_steering_wheel_deg, cfg.max_steering_wheel_deg))
    accel_mps2 = float(
        np.clip(
            (speed_target_mps - state.speed_mps) / dt_s, -cfg.max_decel_mps2, cfg.max_accel_mps2
        )
    )
    speed_mps = max(state.speed_mps + accel_mps2 * dt_s, 0.0)
    accel_mps2 = (speed_mps - state.speed_mps) / dt_s  # what the car did when it stopped
    distance_m = 0.5 * (state.speed_mps + speed_mps) * dt_s
    curvature_1pm = float(curvature_of_steering(wheel_deg, cfg))
    turn_rad = curvature_1pm * distance_m
    h0 = state.heading_rad
    if abs(turn_rad) < STRAIGHT_ARC_RAD:
        dx_m, dy_m = distance_m * math.cos(h0), distance_m * math.sin(h0)
    else:
        dx_m = (math.sin(h0 + turn_rad) - math.sin(h0)) / curvature_1pm
        dy_m = (math.cos(h0) - math.cos(h0 + turn_rad)) / curvature_1pm
    return VehicleState(
        x_m=state.x_m + dx_m,
        y_m=state.y_m + dy_m,
        heading_rad=math.remainder(h0 + turn_rad, math.tau),
        speed_mps=speed_mps,
        steering_wheel_deg=wheel_deg,
        accel_mps2=accel_mps2,
    )
