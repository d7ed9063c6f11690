"""From GPS fixes to HMM observations: which rows are fixes, where the car stood, how noisy.

The matcher decodes *observations*, not raw fixes: a run of fixes of a standing car becomes one
observation at their trimmed mean, so its jitter cannot turn into creeping or U-turns. This module
finds those runs (from the GPS alone, scaled by the trace's own noise) and merges them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semdrive.maps.roadmap import EdgeCandidates


@dataclass(frozen=True)
class Observations:
    """HMM observations: single fixes, or a run of fixes of a standing car merged into one.

    Members of observation k are the valid fixes ``first[k] : first[k] + count[k]``; its position
    is their 20 %-trimmed mean and its time span ``t_in[k]..t_out[k]``.
    """

    x: np.ndarray
    y: np.ndarray
    t_in: np.ndarray
    t_out: np.ndarray
    first: np.ndarray
    count: np.ndarray

    @property
    def size(self) -> int:
        return int(self.x.size)

    @classmethod
    def group(
        cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, standing: np.ndarray, max_gap_s: float
    ) -> Observations:
        """Merge consecutive standing fixes (no time gap over ``max_gap_s``) into one each."""
        n = t.size
        start = np.ones(n, dtype=bool)
        if n > 1:
            start[1:] = ~(standing[1:] & standing[:-1] & (np.diff(t) <= max_gap_s))
        first = np.flatnonzero(start)
        count = np.diff(np.append(first, n))
        ox = x[first].copy()
        oy = y[first].copy()
        for k in np.flatnonzero(count > 1):
            sl = slice(first[k], first[k] + count[k])
            ox[k] = _trimmed_mean(x[sl])
            oy[k] = _trimmed_mean(y[sl])
        return cls(ox, oy, t[first], t[first + count - 1], first, count)


def _trimmed_mean(v: np.ndarray, cut: float = 0.2) -> float:
    """Mean without the lowest and highest ``cut`` share: near the mean's precision on Gaussian
    noise, robust to the odd urban outlier (the median wastes a third of the fixes)."""
    v = np.sort(v)
    k = int(cut * v.size)
    return float(v[k : v.size - k].mean())


def noise_estimate(cand: EdgeCandidates, n_fixes: int, default_m: float) -> float:
    """Per-axis GPS noise of a trace, Newson & Krumm's robust estimate: 1.4826 x the median
    distance from each fix to its nearest road (``default_m`` with fewer than 10 fixes)."""
    if cand.point.size == 0:
        return default_m
    first = np.ones(cand.point.size, dtype=bool)
    first[1:] = cand.point[1:] != cand.point[:-1]
    nearest = cand.distance_m[first]
    if nearest.size < 10:
        return default_m
    return float(1.4826 * np.median(nearest))


def detect_stationary(x: np.ndarray, y: np.ndarray, window: int, radius_m: float) -> np.ndarray:
    """Fixes of a (probably) standing car, from the GPS alone.

    A fix is standing when the mean of the ``window`` fixes before it and the mean of the
    ``window`` fixes after it lie within ``radius_m`` of each other: averaging tames the noise,
    while a car moving at v separates the means by about ``(window + 1) * v * period``.
    """
    n = x.size
    if radius_m <= 0 or window < 1 or n < 3:
        return np.zeros(n, dtype=bool)
    cx = np.concatenate([[0.0], np.cumsum(x)])
    cy = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(n)
    lo = np.maximum(i - window, 0)
    hi = np.minimum(i + 1 + window, n)
    nb = i - lo
    na = hi - (i + 1)
    bx = np.where(nb > 0, (cx[i] - cx[lo]) / np.maximum(nb, 1), x)
    by = np.where(nb > 0, (cy[i] - cy[lo]) / np.maximum(nb, 1), y)
    ax = np.where(na > 0, (cx[hi] - cx[i + 1]) / np.maximum(na, 1), x)
    ay = np.where(na > 0, (cy[hi] - cy[i + 1]) / np.maximum(na, 1), y)
    return np.hypot(ax - bx, ay - by) < radius_m


def distinct_fix_rows(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Indices of the rows where a new GPS fix starts (finite and different from the row before)."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    finite = np.isfinite(lat) & np.isfinite(lon)
    if lat.size == 0:
        return np.zeros(0, dtype=np.int64)
    change = np.ones(lat.size, dtype=bool)
    change[1:] = (lat[1:] != lat[:-1]) | (lon[1:] != lon[:-1])
    return np.flatnonzero(finite & change)
