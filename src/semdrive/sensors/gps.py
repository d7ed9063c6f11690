"""GPS receiver of the embedded world.

Fixes arrive at ``rate_hz`` (1 Hz by default) and are held between updates in
the 10 Hz recording, as in Drive360. Each fix is the true position plus white
noise, a slowly drifting bias (an Ornstein-Uhlenbeck process per axis, as from
changing satellite geometry) and, at ``outlier_rate``, an urban multipath
outlier. ``gpsPrecision`` is filled honestly: the 1-sigma horizontal error of
the model the fix was drawn from (white noise and drift together, or the
outlier spread for an outlier fix).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import Geod

_GEOD = Geod(ellps="WGS84")


@dataclass(frozen=True)
class GpsConfig:
    rate_hz: float = 1.0
    noise_m: float = 3.0
    drift_m: float = 2.0
    drift_tau_s: float = 120.0
    outlier_rate: float = 0.01
    outlier_m: float = 25.0


@dataclass(frozen=True)
class GpsTrack:
    """The receiver's output at every recording row, fixes held between updates."""

    latitude: np.ndarray
    longitude: np.ndarray
    precision_m: np.ndarray
    error_m: np.ndarray  # true horizontal error of the held fix (ground truth only)
    is_fix: np.ndarray  # True on rows where a new fix arrived
    is_outlier: np.ndarray


def _drift(n: int, dt_s: float, cfg: GpsConfig, rng: np.random.Generator) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck bias (n, 2) in metres with std ``drift_m``."""
    phi = np.exp(-dt_s / cfg.drift_tau_s)
    innovation = cfg.drift_m * np.sqrt(1.0 - phi * phi)
    bias = np.empty((n, 2))
    bias[0] = rng.normal(0.0, cfg.drift_m, size=2)
    shocks = rng.normal(0.0, innovation, size=(n, 2))
    for i in range(1, n):
        bias[i] = phi * bias[i - 1] + shocks[i]
    return bias


def simulate_gps(
    time_s: np.ndarray,
    true_lat: np.ndarray,
    true_lon: np.ndarray,
    cfg: GpsConfig,
    rng: np.random.Generator,
) -> GpsTrack:
    """Noisy, drifting, occasionally jumping fixes, held at every row between updates."""
    time_s = np.asarray(time_s, dtype=float)
    n = len(time_s)
    period_s = 1.0 / cfg.rate_hz
    fix_slot = np.floor((time_s - time_s[0]) / period_s + 1e-6).astype(int)
    is_fix = np.concatenate([[True], np.diff(fix_slot) > 0]) if n else np.zeros(0, bool)
    fix_rows = np.flatnonzero(is_fix)
    m = len(fix_rows)

    offset = _drift(m, period_s, cfg, rng) + rng.normal(0.0, cfg.noise_m, size=(m, 2))
    is_outlier_fix = rng.random(m) < cfg.outlier_rate
    jump = rng.normal(0.0, cfg.outlier_m, size=(m, 2))
    offset[is_outlier_fix] += jump[is_outlier_fix]
    sigma = np.where(is_outlier_fix, cfg.outlier_m, np.hypot(cfg.noise_m, cfg.drift_m)).astype(
        float
    )

    east, north = offset[:, 0], offset[:, 1]
    distance_m = np.hypot(east, north)
    azimuth_deg = np.degrees(np.arctan2(east, north))
    lon, lat, _ = _GEOD.fwd(true_lon[fix_rows], true_lat[fix_rows], azimuth_deg, distance_m)

    held = np.cumsum(is_fix) - 1  # index of the fix each row holds
    row_lat = np.asarray(lat)[held]
    row_lon = np.asarray(lon)[held]
    _, _, err = _GEOD.inv(true_lon, true_lat, row_lon, row_lat)
    outlier_rows = np.zeros(n, dtype=bool)
    outlier_rows[fix_rows] = is_outlier_fix
    return GpsTrack(
        latitude=row_lat,
        longitude=row_lon,
        precision_m=sigma[held],
        error_m=np.asarray(err),
        is_fix=is_fix,
        is_outlier=outlier_rows,
    )
