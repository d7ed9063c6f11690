"""Timing along a matched route: where the car was on its (fixed) route at each time.

The HMM fixes the route; the positions of the decoded states along it are still noisy in time. A
penalised least-squares track smooths them, then isotonic regression makes them monotone, so the
jitter of a slow or standing car pools to its mean instead of ratcheting forward as a forward-only
HMM would.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solveh_banded
from scipy.optimize import isotonic_regression


def route_anchors(
    t_in: np.ndarray,
    t_out: np.ndarray,
    count: np.ndarray,
    position_m: np.ndarray,
    length_m: float,
    sigma_m: float,
    q: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Time-position anchors ``(time_s, position_m)`` of one chain along its route.

    Each decoded observation spans ``t_in..t_out`` with ``count`` fixes at route coordinate
    ``position_m``. A standing group anchors both its first and its last time (half its weight
    each), so the car stays put between them. The positions are smoothed
    (:func:`smooth_along_route`), made non-decreasing and kept on the route ``[0, length_m]``.
    """
    long = t_out > t_in
    anchor_t = np.concatenate([t_in, t_out[long]])
    anchor_z = np.concatenate([position_m, position_m[long]])
    fixes = count.astype(np.float64)
    weight = np.concatenate([np.where(long, 0.5, 1.0) * fixes, 0.5 * fixes[long]])
    order = np.argsort(anchor_t, kind="stable")
    anchor_t, anchor_z, weight = anchor_t[order], anchor_z[order], weight[order]
    fit = smooth_along_route(anchor_t, anchor_z, weight, sigma_m, q)
    if fit.size > 1:
        fit = isotonic_regression(fit).x
    return anchor_t, np.clip(fit, 0.0, length_m)


def smooth_along_route(
    t: np.ndarray, z: np.ndarray, w: np.ndarray, sigma_m: float, q: float
) -> np.ndarray:
    """Penalised least-squares smoothing of route coordinates ``z`` over time ``t``.

    Minimises ``sum w (p - z)^2 / sigma^2 + sum dv^2 / (q * dt)``, the MAP track of a vehicle whose
    acceleration is white noise of density ``q`` (m^2/s^3) seen through along-track errors of
    ``sigma_m``; dv are the velocity changes between consecutive anchors. A pentadiagonal solve
    (Whittaker smoother for uneven spacing), then one Huber reweighting pass against outliers.
    """
    n = t.size
    if n < 3 or q <= 0:
        return z.copy()
    h = np.maximum(np.diff(t), 0.05)
    a = 1.0 / h[:-1]
    c = 1.0 / h[1:]
    b = -(a + c)
    cw = 1.0 / (q * 0.5 * (h[:-1] + h[1:]))
    pen_main = np.zeros(n)
    pen_main[:-2] += cw * a * a
    pen_main[1:-1] += cw * b * b
    pen_main[2:] += cw * c * c
    off1 = np.zeros(n - 1)
    off1[:-1] += cw * a * b
    off1[1:] += cw * b * c
    off2 = cw * a * c
    ab = np.zeros((3, n))
    ab[0, 2:] = off2
    ab[1, 1:] = off1
    inv_var = 1.0 / sigma_m**2
    ww = w.astype(np.float64)
    p = z
    for _ in range(2):
        ab[2] = pen_main + ww * inv_var
        p = solveh_banded(ab, ww * inv_var * z, check_finite=False)
        r = np.abs(z - p)
        ww = w * np.minimum(1.0, 2.0 * sigma_m / np.maximum(r, 1e-9))
    return p
