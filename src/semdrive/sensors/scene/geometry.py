"""Vectorised geometry helpers of the scene layers: polylines, quads, billboards, CSR ranges.

Every helper is plain numpy / shapely on arrays of many objects at once, because a map
has tens of thousands of lanes, wall pieces and trees.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

# ------------------------------------------------------------------------ polylines


def clean_polyline(pts: np.ndarray) -> np.ndarray:
    """Drop repeated vertices, which would give zero-length segments (no direction)."""
    if len(pts) < 2:
        return pts
    keep = np.ones(len(pts), bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    return pts[keep]


def offset_polyline(pts: np.ndarray, offset_m: float) -> np.ndarray:
    """Offset a polyline to its left by ``offset_m`` (negative = right), mitred joints."""
    d = np.diff(pts, axis=0)
    seg_len = np.hypot(d[:, 0], d[:, 1])
    n_seg = np.column_stack([-d[:, 1], d[:, 0]]) / seg_len[:, None]
    n_v = np.empty_like(pts)
    n_v[0] = n_seg[0]
    n_v[-1] = n_seg[-1]
    if len(pts) > 2:
        mid = n_seg[:-1] + n_seg[1:]
        mid /= np.maximum(np.hypot(mid[:, 0], mid[:, 1]), 1e-9)[:, None]
        cos_half = np.maximum(np.sum(mid * n_seg[1:], axis=1), 0.4)
        n_v[1:-1] = mid / cos_half[:, None]
    return pts + offset_m * n_v


def cumlen(pts: np.ndarray) -> np.ndarray:
    """Arc length at every vertex of a polyline (0 at the first)."""
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])


def points_at(pts: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (k, 2) of a polyline at the arc lengths ``s`` (``cum`` = its ``cumlen``)."""
    return np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])


def sample_along(pts: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points about every ``spacing_m`` along a polyline (both ends included), and their
    arc lengths (the last one is the polyline's length)."""
    cum = cumlen(pts)
    s = np.linspace(0, cum[-1], max(2, int(cum[-1] / spacing_m) + 1))
    return points_at(pts, cum, s), s


def point_at(pts: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and unit direction of a polyline at arc length ``s``."""
    cum = cumlen(pts)
    s = float(np.clip(s, 0.0, cum[-1]))
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(pts) - 2))
    d = pts[i + 1] - pts[i]
    ln = max(float(np.hypot(*d)), 1e-9)
    t = (s - cum[i]) / ln
    return pts[i] + t * d, d / ln


def right_of(pts: np.ndarray, s: float, lateral_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The point ``lateral_m`` to the right of a polyline at arc length ``s``, and the
    polyline's unit direction there (roadside objects stand right of their lane)."""
    p, d = point_at(pts, s)
    return p + np.array([d[1], -d[0]]) * lateral_m, d


def interval_quads(pts: np.ndarray, s0: np.ndarray, s1: np.ndarray, width_m: float) -> np.ndarray:
    """Straight quads (k, 4, 2) covering the arc-length intervals [s0, s1] of a polyline."""
    cum = cumlen(pts)
    a = points_at(pts, cum, s0)
    b = points_at(pts, cum, s1)
    d = b - a
    ln = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
    n = np.column_stack([-d[:, 1], d[:, 0]]) / ln[:, None] * (width_m / 2)
    return np.stack([a - n, b - n, b + n, a + n], axis=1)


def dash_intervals(
    length_m: float, dash_m: float, gap_m: float, phase_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Arc-length intervals of a dashed line; stubs under a fifth of a dash are dropped."""
    s0 = np.arange(phase_m, length_m, dash_m + gap_m)
    s1 = np.minimum(s0 + dash_m, length_m)
    keep = s1 - s0 > 0.2 * dash_m
    return s0[keep], s1[keep]


def split_segments(
    a: np.ndarray, b: np.ndarray, max_len_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut segments a -> b into equal pieces of at most ``max_len_m``.

    Returns the source segment of every piece and the pieces' ends; short pieces keep
    culling and painter's sorting of long walls and fences accurate.
    """
    length = np.hypot(*(b - a).T)
    n_piece = np.maximum(1, np.ceil(length / max_len_m)).astype(int)
    rep = np.repeat(np.arange(len(a)), n_piece)
    k = np.arange(len(rep)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
    t0 = (k / n_piece[rep])[:, None]
    t1 = ((k + 1) / n_piece[rep])[:, None]
    pa = a[rep] + t0 * (b[rep] - a[rep])
    pb = a[rep] + t1 * (b[rep] - a[rep])
    return rep, pa, pb


# ------------------------------------------------------------------------- polygons


def lane_polygons(centre_lines: Sequence[np.ndarray], widths_m: Sequence[float]) -> list:
    """Lane surfaces: centre lines buffered by half their width, flat ends, mitred joins."""
    lines = np.array([shapely.LineString(p) for p in centre_lines], dtype=object)
    polygons = shapely.buffer(
        lines, np.asarray(widths_m) / 2, cap_style="flat", join_style="mitre", mitre_limit=3.0
    )
    return polygons.tolist()


def polygon(outer: np.ndarray, inners: Sequence[np.ndarray] = ()) -> shapely.Geometry | None:
    """A valid polygon of a ring and its holes (repaired if needed), None if degenerate."""
    if len(outer) < 3:
        return None
    poly = shapely.Polygon(outer, [r for r in inners if len(r) >= 3])
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    return poly if not poly.is_empty else None


def concat_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Indices of the concatenated ranges [starts[i], starts[i] + counts[i])."""
    counts = np.asarray(counts, np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(counts)
    rep = np.repeat(np.asarray(starts, np.int64) - (ends - counts), counts)
    return rep + np.arange(total, dtype=np.int64)


# ------------------------------------------------------------------- solid shapes


def vertical_quads(
    a: np.ndarray, b: np.ndarray, z0: np.ndarray | float, z1: np.ndarray | float
) -> np.ndarray:
    """Upright quads (G, 4, 3) over the ground segments a -> b, from height z0 to z1.

    ``z0`` / ``z1`` are scalars or one height per quad; vertex order a, b at z0 then
    b, a at z1, so the face normal is the segment's right-hand side.
    """
    quad = np.empty((len(a), 4, 3))
    quad[:, 0, :2], quad[:, 1, :2], quad[:, 2, :2], quad[:, 3, :2] = a, b, b, a
    quad[:, :2, 2] = np.asarray(z0)[..., None]
    quad[:, 2:, 2] = np.asarray(z1)[..., None]
    return quad


def billboard(anchor: np.ndarray, u: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Billboard vertices: xyz at the anchor (G, n, 3) plus their offsets u (G, n)."""
    g = len(anchor)
    xyz = np.empty((g, u.shape[1], 3))
    xyz[:, :, 0] = anchor[:, None, 0]
    xyz[:, :, 1] = anchor[:, None, 1]
    xyz[:, :, 2] = z
    return xyz, u


def pole_billboard(
    foot: np.ndarray, half_width_m: float, height_m: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Upright pole billboards (G, 4) from the ground at ``foot`` up to ``height_m``."""
    g = len(foot)
    u = np.tile(np.array([-half_width_m, half_width_m, half_width_m, -half_width_m]), (g, 1))
    top = np.broadcast_to(np.asarray(height_m, np.float64), (g,))
    z = np.stack([np.zeros(g), np.zeros(g), top, top], axis=1)
    return billboard(foot, u, z)


def ngon(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cosines and sines of a regular n-gon's vertices (flat side at the bottom)."""
    a = (np.arange(n) + 0.5) * (2 * np.pi / n)
    return np.cos(a), np.sin(a)


def box_faces(
    pos: np.ndarray,
    d: np.ndarray,
    right: np.ndarray,
    zc: np.ndarray,
    hw: float,
    hd: float,
    hh: float,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The 4 side faces and the bottom face of boxes centred at pos (front faces -d)."""
    g = len(pos)
    z0 = zc - hh
    z1 = zc + hh
    faces = []
    for sd, sr in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        if sd != 0:  # front (-d) / back (+d)
            c = pos + sd * hd * d
            p0, p1 = c - hw * right, c + hw * right
            nrm = sd * d
        else:
            c = pos + sr * hw * right
            p0, p1 = c - hd * d, c + hd * d
            nrm = sr * right
        faces.append((vertical_quads(p0, p1, z0, z1), np.column_stack([nrm, np.zeros(g)])))
    bottom = np.empty((g, 4, 3))
    for k, (a, b) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        bottom[:, k, :2] = pos + a * hd * d + b * hw * right
    bottom[:, :, 2] = z0[:, None]
    faces.append((bottom, np.tile(np.array([0.0, 0.0, -1.0]), (g, 1))))
    return faces
