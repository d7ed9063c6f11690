"""Geometry of the driven path: one smoothing that the ego's speed planner and the sensors share.

SUMO moves a vehicle along lane polylines: its heading jumps at every polyline vertex, and
where a lane meets a junction-internal lane the curvature jumps from 0 to the turn's. A human
driver does not follow such a path: the car's path is smooth, and how far a driver smooths
depends on how fast they go (a look-ahead in time, not in metres). So the *driven path* is
SUMO's path smoothed with a Gaussian whose width in metres is the speed times
``smoothing_s`` (at least ``min_smoothing_m``). The camera, the CAN steering and the ground
truth all read this one path, and the ego's curve-speed planner
(:mod:`semdrive.world.ego_speed`) evaluates the curvature of its planned route with the same
function, so the lateral acceleration it plans is the one the sensors later measure.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

RESAMPLE_STEP_M = 0.5


@dataclass(frozen=True)
class PathSmoothing:
    """How much a driver smooths the lane path.

    The positions are smoothed in time (a Gaussian of ``smoothing_s``), then the path in space
    (a Gaussian of ``min_smoothing_m``, which matters only at walking pace): at a steady
    speed v that is one Gaussian of sigma = sqrt((v * smoothing_s)^2 + min_smoothing_m^2)."""

    smoothing_s: float = 0.35
    min_smoothing_m: float = 1.5

    def sigma_m(self, speed_mps: np.ndarray | float) -> np.ndarray:
        v = np.asarray(speed_mps, dtype=float)
        return np.hypot(v * self.smoothing_s, self.min_smoothing_m)


@dataclass(frozen=True)
class SmoothPath:
    distance_m: np.ndarray  # cumulative distance along the smoothed path at each sample
    x: np.ndarray  # smoothed position (SUMO net metres)
    y: np.ndarray
    heading_rad: np.ndarray  # 0 = +x (east), counter-clockwise positive, unwrapped
    curvature_1pm: np.ndarray  # signed, positive = turning left


def arc_length_m(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cumulative distance along the positions."""
    step = np.hypot(np.diff(x), np.diff(y))
    return np.concatenate([[0.0], np.cumsum(step)])


def _gaussian(values: np.ndarray, sigma_samples: float) -> np.ndarray:
    """Gaussian smoothing of a sampled curve; the ends are extended along their tangents
    (an odd reflection), so a path is not bent towards its end points."""
    if sigma_samples <= 0:
        return values
    pad = min(int(4 * sigma_samples) + 1, len(values) - 1)
    padded = np.pad(values, pad, mode="reflect", reflect_type="odd")
    smoothed = gaussian_filter1d(padded, sigma_samples, mode="nearest")
    return smoothed[pad : len(smoothed) - pad]


def _resample(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """(s of the samples, s_grid, x, y): the curve on a uniform arc-length grid."""
    s = arc_length_m(x, y)
    s_grid = np.arange(int(s[-1] / RESAMPLE_STEP_M) + 1) * RESAMPLE_STEP_M
    keep = np.concatenate([[True], np.diff(s) > 1e-9])  # np.interp needs increasing s
    return s, s_grid, np.interp(s_grid, s[keep], x[keep]), np.interp(s_grid, s[keep], y[keep])


def _heading_curvature(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dx, dy = np.gradient(xs, RESAMPLE_STEP_M), np.gradient(ys, RESAMPLE_STEP_M)
    ddx, ddy = np.gradient(dx, RESAMPLE_STEP_M), np.gradient(dy, RESAMPLE_STEP_M)
    heading = np.unwrap(np.arctan2(dy, dx))
    curvature = (dx * ddy - dy * ddx) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-9)
    return heading, curvature


def curve_curvatures(
    x: np.ndarray, y: np.ndarray, sigmas_m: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """(s_grid, signed curvature per sigma: (len(sigmas_m), len(s_grid))) of a polyline
    resampled once on a ``RESAMPLE_STEP_M`` arc-length grid and smoothed in space with a
    Gaussian of each ``sigma_m``: the curvature drivers at the speeds of
    ``PathSmoothing.sigma_m`` give the path."""
    _, s_grid, xs, ys = _resample(np.asarray(x, float), np.asarray(y, float))
    if len(s_grid) < 3:
        return s_grid, np.zeros((len(sigmas_m), len(s_grid)))
    rows = []
    for sigma_m in sigmas_m:
        sigma = sigma_m / RESAMPLE_STEP_M
        rows.append(_heading_curvature(_gaussian(xs, sigma), _gaussian(ys, sigma))[1])
    return s_grid, np.asarray(rows)


def curve_curvature(x: np.ndarray, y: np.ndarray, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(s_grid, signed curvature) for one ``sigma_m`` (see :func:`curve_curvatures`)."""
    s_grid, rows = curve_curvatures(x, y, [sigma_m])
    return s_grid, rows[0]


def smooth_path(
    x: np.ndarray,
    y: np.ndarray,
    fallback_heading_rad: np.ndarray,
    rate_hz: float,
    smoothing: PathSmoothing | None = None,
) -> SmoothPath:
    """The driven path at each sample (``rate_hz``): smoothed position, heading, curvature.

    ``fallback_heading_rad`` (the simulator's heading) is used where the path is too short to
    have a geometry of its own (a drive of a few metres).
    """
    smoothing = smoothing or PathSmoothing()
    sigma_t = smoothing.smoothing_s * rate_hz
    x = _gaussian(np.asarray(x, dtype=float), sigma_t)
    y = _gaussian(np.asarray(y, dtype=float), sigma_t)
    s, s_grid, xs, ys = _resample(x, y)
    if len(s_grid) < 5:
        heading = np.unwrap(np.asarray(fallback_heading_rad, float))
        return SmoothPath(s, x, y, heading, np.zeros_like(x))
    sigma = smoothing.min_smoothing_m / RESAMPLE_STEP_M
    sx, sy = _gaussian(xs, sigma), _gaussian(ys, sigma)
    heading_grid, kappa_grid = _heading_curvature(sx, sy)
    return SmoothPath(
        distance_m=s,
        x=np.interp(s, s_grid, sx),
        y=np.interp(s, s_grid, sy),
        heading_rad=np.interp(s, s_grid, heading_grid),
        curvature_1pm=np.interp(s, s_grid, kappa_grid),
    )
