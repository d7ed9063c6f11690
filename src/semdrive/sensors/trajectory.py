"""Geometry of the driven path: arc length, smoothed heading and curvature.

SUMO's own heading follows lane polylines and kinks at their vertices; the
camera and the CAN steering both need what a real car does instead: a smooth
path. Positions are resampled by arc length (stops repeat positions and must
not divide by zero), smoothed with a Savitzky-Golay filter, and differentiated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

RESAMPLE_STEP_M = 0.5


@dataclass(frozen=True)
class SmoothPath:
    distance_m: np.ndarray  # cumulative distance driven at each sample
    heading_rad: np.ndarray  # 0 = +x (east), counter-clockwise positive, unwrapped
    curvature_1pm: np.ndarray  # signed, positive = turning left


def arc_length_m(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cumulative distance driven along the positions."""
    step = np.hypot(np.diff(x), np.diff(y))
    return np.concatenate([[0.0], np.cumsum(step)])


def smooth_path(
    x: np.ndarray,
    y: np.ndarray,
    fallback_heading_rad: np.ndarray,
    smoothing_window_m: float = 8.0,
) -> SmoothPath:
    """Smoothed heading and curvature of the path at each sample.

    ``fallback_heading_rad`` (the simulator's heading) is used where the path is
    too short to have a geometry of its own (a drive shorter than the window).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    s = arc_length_m(x, y)
    total = float(s[-1]) if len(s) else 0.0
    n_grid = int(total / RESAMPLE_STEP_M) + 1
    window = round(smoothing_window_m / RESAMPLE_STEP_M) | 1  # odd
    if n_grid <= window:
        return SmoothPath(s, np.unwrap(np.asarray(fallback_heading_rad, float)), np.zeros_like(x))
    s_grid = np.linspace(0.0, total, n_grid)
    keep = np.concatenate([[True], np.diff(s) > 1e-9])  # np.interp needs increasing s
    xs = np.interp(s_grid, s[keep], x[keep])
    ys = np.interp(s_grid, s[keep], y[keep])
    ds = s_grid[1] - s_grid[0]
    derivatives = ((xs, 1), (ys, 1), (xs, 2), (ys, 2))
    dx, dy, ddx, ddy = (savgol_filter(v, window, 3, deriv=d, delta=ds) for v, d in derivatives)
    heading_grid = np.unwrap(np.arctan2(dy, dx))
    kappa_grid = (dx * ddy - dy * ddx) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-9)
    return SmoothPath(
        distance_m=s,
        heading_rad=np.interp(s, s_grid, heading_grid),
        curvature_1pm=np.interp(s, s_grid, kappa_grid),
    )
