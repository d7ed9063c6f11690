"""Visual map renders: the HERE-style route render and the TomTom-like baseline render.

HERE-style (the paper's "Visual Rendering"): a 200 m x 200 m window, 575 x 575 px by default,
centred on the map-matched position and rotated so that the car's heading (the route's heading
there) points up; the road network drawn by class, the past route and the future route
highlighted in their own colours. Models use a smaller copy; :class:`RenderConfig` draws it
directly at that size (widths are in metres, so the picture is the same, only coarser), which is
faster than resizing a 575 px render.

TomTom-like (the ``hecker2018`` baseline): the same drawing, but as the phone app of Drive360 saw
it: centred on the *raw* GPS fix (noisy, held at 1 Hz), rotated by the heading of the GPS track,
and late by ``lag_s`` (the app was not synchronised to the cameras), i.e. row ``t`` shows what
the app knew at ``t - lag_s``. :func:`plan_renders` works out both sets of inputs per row.

Drawing is OpenCV on pre-split, pre-binned geometry: every road link is cut into pieces of at
most half a grid cell, pieces are binned by cell, and a render fetches the cells around the
centre, transforms only those pieces (one vectorised rotation) and draws each road class with one
``cv2.polylines`` call, in fixed-point coordinates for sub-pixel placement. Images are RGB
``uint8`` arrays (write them with :func:`write_png`, which converts for OpenCV).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from semdrive.maps.roadmap import RoadMap
from semdrive.maps.route import RoutePath, RouteTrack

_SHIFT = 4  # fixed-point bits of the pixel coordinates handed to OpenCV
_ONE = 1 << _SHIFT

Rgb = tuple[int, int, int]


@dataclass(frozen=True)
class RoadClassStyle:
    """How one group of road classes is drawn: colour and width (metres, scaled to pixels)."""

    colour_rgb: Rgb
    width_m: float


@dataclass(frozen=True)
class RenderStyle:
    """Colours and widths of a render. ``groups`` are drawn in order (minor roads first, so the
    major ones lie on top); ``group_of_class`` maps an OSM highway class to a group index
    (classes not listed use ``default_group``). ``past_rgb`` None leaves the past route plain."""

    background_rgb: Rgb
    groups: tuple[RoadClassStyle, ...]
    group_of_class: Mapping[str, int]
    default_group: int
    past_rgb: Rgb | None
    future_rgb: Rgb
    route_width_m: float
    marker_rgb: Rgb
    marker_size_m: float = 7.0


_CLASS_GROUPS = {
    "service": 0,
    "living_street": 1,
    "residential": 1,
    "unclassified": 1,
    "tertiary": 2,
    "tertiary_link": 2,
    "secondary": 2,
    "secondary_link": 2,
    "primary": 3,
    "primary_link": 3,
    "trunk": 4,
    "trunk_link": 4,
    "motorway": 4,
    "motorway_link": 4,
}

#: HERE-style: a light map with class colours, past route violet-grey, future route blue.
HERE_STYLE = RenderStyle(
    background_rgb=(236, 232, 224),
    groups=(
        RoadClassStyle((255, 255, 255), 4.0),  # service
        RoadClassStyle((255, 255, 255), 7.0),  # residential, unclassified, living street
        RoadClassStyle((255, 236, 160), 9.0),  # tertiary, secondary
        RoadClassStyle((252, 196, 104), 11.0),  # primary
        RoadClassStyle((232, 132, 76), 13.0),  # trunk, motorway
    ),
    group_of_class=_CLASS_GROUPS,
    default_group=1,
    past_rgb=(150, 130, 180),
    future_rgb=(40, 110, 220),
    route_width_m=5.0,
    marker_rgb=(200, 30, 40),
)

#: TomTom-like: the navigation app's palette: grey-green ground, white and yellow roads, the
#: planned route cyan; the driven part is not highlighted.
TOMTOM_STYLE = RenderStyle(
    background_rgb=(214, 222, 206),
    groups=(
        RoadClassStyle((244, 244, 240), 4.0),
        RoadClassStyle((250, 250, 250), 7.0),
        RoadClassStyle((250, 250, 250), 9.0),
        RoadClassStyle((250, 226, 120), 11.0),
        RoadClassStyle((250, 190, 90), 13.0),
    ),
    group_of_class=_CLASS_GROUPS,
    default_group=1,
    past_rgb=None,
    future_rgb=(30, 170, 230),
    route_width_m=6.0,
    marker_rgb=(40, 40, 40),
)


@dataclass(frozen=True)
class RenderConfig:
    """Size of a render: ``extent_m`` of ground across ``size_px`` pixels (square)."""

    size_px: int = 575
    extent_m: float = 200.0
    antialias: bool = False  # cv2.LINE_AA: smoother, about 2x slower
    marker: bool = True  # draw the car's position (the centre) as a triangle
    min_width_px: int = 1

    @property
    def px_per_m(self) -> float:
        return self.size_px / self.extent_m


@dataclass
class MapRenderer:
    """Draws heading-up map windows of one road map (see the module docstring)."""

    road_map: RoadMap
    config: RenderConfig = field(default_factory=RenderConfig)
    style: RenderStyle = HERE_STYLE
    cell_m: float = 50.0

    def __post_init__(self) -> None:
        rm = self.road_map
        link_first = np.ones(rm.n_edges, dtype=bool)
        link_first[1:] = rm.edge_link[1:] != rm.edge_link[:-1]
        canon = np.flatnonzero(link_first)  # one directed edge per undirected road piece
        group_of = np.array(
            [
                self.style.group_of_class.get(str(h), self.style.default_group)
                for h in rm.edge_highway
            ],
            dtype=np.int64,
        )
        starts = rm.edge_coord_ptr[canon]
        nseg = rm.edge_coord_ptr[canon + 1] - starts - 1
        first_of = np.repeat(np.cumsum(nseg) - nseg, nseg)
        a_idx = np.repeat(starts, nseg) + (np.arange(int(nseg.sum())) - first_of)
        a, b = rm.coords_xy[a_idx], rm.coords_xy[a_idx + 1]
        grp = np.repeat(group_of[canon], nseg)
        # split segments into pieces no longer than half a cell
        piece_m = 0.5 * self.cell_m
        n_pieces = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / piece_m)).astype(np.int64)
        seg = np.repeat(np.arange(a.shape[0]), n_pieces)
        k = np.arange(int(n_pieces.sum())) - np.repeat(np.cumsum(n_pieces) - n_pieces, n_pieces)
        f0 = (k / n_pieces[seg])[:, None]
        f1 = ((k + 1) / n_pieces[seg])[:, None]
        pa = a[seg] + (b[seg] - a[seg]) * f0
        pb = a[seg] + (b[seg] - a[seg]) * f1
        grp = grp[seg]
        # bin by the cell of the piece's midpoint, rows of cells contiguous
        lo = np.minimum(pa, pb).min(axis=0) if pa.size else np.zeros(2)
        self._origin = lo - self.cell_m
        mid = 0.5 * (pa + pb)
        cell = np.floor((mid - self._origin) / self.cell_m).astype(np.int64)
        self._nx = int(cell[:, 0].max()) + 2 if cell.size else 1
        self._ny = int(cell[:, 1].max()) + 2 if cell.size else 1
        key = cell[:, 1] * self._nx + cell[:, 0]
        order = np.lexsort((grp, key))
        self._a, self._b, self._grp = pa[order], pb[order], grp[order]
        self._ptr = np.searchsorted(key[order], np.arange(self._nx * self._ny + 1))
        self._n_groups = len(self.style.groups)
        n = self.config.size_px
        # a ready background: broadcasting a colour into an image is ~50x slower than a copy
        self._background = np.empty((n, n, 3), dtype=np.uint8)
        self._background[:, :] = np.asarray(self.style.background_rgb, dtype=np.uint8)

    # ------------------------------------------------------------------ drawing
    def _pieces_near(self, x: float, y: float, radius_m: float) -> np.ndarray:
        """Indices of the pieces whose cell may reach within ``radius_m`` of ``(x, y)``."""
        c = self.cell_m
        ix0 = max(math.floor((x - radius_m - self._origin[0]) / c) - 1, 0)
        ix1 = min(math.floor((x + radius_m - self._origin[0]) / c) + 1, self._nx - 1)
        iy0 = max(math.floor((y - radius_m - self._origin[1]) / c) - 1, 0)
        iy1 = min(math.floor((y + radius_m - self._origin[1]) / c) + 1, self._ny - 1)
        if ix1 < ix0 or iy1 < iy0:
            return np.zeros(0, dtype=np.int64)
        rows = np.arange(iy0, iy1 + 1) * self._nx
        lo = self._ptr[rows + ix0]
        hi = self._ptr[rows + ix1 + 1]
        counts = hi - lo
        total = int(counts.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64)
        return np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(total)

    def _to_px(self, xy: np.ndarray, x: float, y: float, heading_rad: float) -> np.ndarray:
        """Map metres -> fixed-point pixels of a heading-up window centred on ``(x, y)``."""
        cfg = self.config
        scale = cfg.px_per_m * _ONE
        theta = 0.5 * math.pi - heading_rad  # rotates the heading onto +y (up)
        c, s = math.cos(theta) * scale, math.sin(theta) * scale
        half = 0.5 * cfg.size_px * _ONE
        dx = xy[..., 0] - x
        dy = xy[..., 1] - y
        out = np.empty(xy.shape, dtype=np.int32)
        out[..., 0] = np.rint(half + c * dx - s * dy)
        out[..., 1] = np.rint(half - (s * dx + c * dy))
        return out

    def _width_px(self, width_m: float) -> int:
        return max(self.config.min_width_px, round(width_m * self.config.px_per_m))

    def render(
        self,
        x: float,
        y: float,
        heading_rad: float,
        path: RoutePath | None = None,
        s_m: float | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """One heading-up render centred on ``(x, y)`` (map metres), RGB ``uint8``.

        With a ``path`` and a path coordinate ``s_m``, the route behind ``s_m`` is drawn as the
        past route and the route ahead as the future route. A non-finite centre gives a blank
        image; a non-finite heading draws north-up. ``out`` is reused when given.
        """
        cfg, st = self.config, self.style
        n = cfg.size_px
        if out is None:
            out = np.empty((n, n, 3), dtype=np.uint8)
        np.copyto(out, self._background)
        if not (math.isfinite(x) and math.isfinite(y)):
            return out
        if not math.isfinite(heading_rad):
            heading_rad = 0.5 * math.pi
        line = cv2.LINE_AA if cfg.antialias else cv2.LINE_8
        reach = 0.5 * math.sqrt(2.0) * cfg.extent_m
        idx = self._pieces_near(x, y, reach)
        if idx.size:
            pts = np.empty((idx.size, 2, 2), dtype=np.float64)
            pts[:, 0] = self._a[idx]
            pts[:, 1] = self._b[idx]
            px = self._to_px(pts, x, y, heading_rad)
            grp = self._grp[idx]
            order = np.argsort(grp, kind="stable")
            px, grp = px[order], grp[order]
            bounds = np.searchsorted(grp, np.arange(self._n_groups + 1))
            for g, style in enumerate(st.groups):
                if bounds[g + 1] > bounds[g]:
                    cv2.polylines(
                        out,
                        px[bounds[g] : bounds[g + 1]],
                        False,
                        style.colour_rgb,
                        self._width_px(style.width_m),
                        line,
                        _SHIFT,
                    )
        if path is not None and s_m is not None and math.isfinite(s_m):
            width = self._width_px(st.route_width_m)
            if st.past_rgb is not None:
                past = path.polyline(s_m - reach, s_m)
                if past.shape[0] >= 2:
                    cv2.polylines(
                        out,
                        [self._to_px(past, x, y, heading_rad)],
                        False,
                        st.past_rgb,
                        width,
                        line,
                        _SHIFT,
                    )
            future = path.polyline(s_m, s_m + reach)
            if future.shape[0] >= 2:
                cv2.polylines(
                    out,
                    [self._to_px(future, x, y, heading_rad)],
                    False,
                    st.future_rgb,
                    width,
                    line,
                    _SHIFT,
                )
        if cfg.marker:
            r = st.marker_size_m * cfg.px_per_m * _ONE
            h = 0.5 * n * _ONE
            tri = np.array(
                [[h, h - r], [h - 0.6 * r, h + 0.6 * r], [h + 0.6 * r, h + 0.6 * r]], dtype=np.int32
            )
            cv2.fillPoly(out, [tri], st.marker_rgb, line, _SHIFT)
        return out


# ---------------------------------------------------------------------- per-row render inputs
def gps_track_heading(x: np.ndarray, y: np.ndarray, min_move_m: float = 2.0) -> np.ndarray:
    """Heading (rad) of a held-fix GPS track at every row, as a phone app derives it.

    At each new fix the heading is the direction from the previous fix; moves shorter than
    ``min_move_m`` (standing still, jitter) keep the previous heading. Rows between fixes hold
    the heading of their fix; rows before the first usable move take the first one.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = x.size
    finite = np.isfinite(x) & np.isfinite(y)
    new = finite.copy()
    new[1:] &= (x[1:] != x[:-1]) | (y[1:] != y[:-1])
    fix = np.flatnonzero(new)
    heading = np.full(fix.size, np.nan)
    if fix.size >= 2:
        dx, dy = np.diff(x[fix]), np.diff(y[fix])
        moved = np.hypot(dx, dy) >= min_move_m
        heading[1:] = np.where(moved, np.arctan2(dy, dx), np.nan)
    valid = np.flatnonzero(np.isfinite(heading))
    if valid.size == 0:
        return np.full(n, np.nan)
    # forward fill, then back fill the start
    last = np.maximum.accumulate(np.where(np.isfinite(heading), np.arange(fix.size), -1))
    heading = np.where(last >= 0, heading[np.maximum(last, 0)], heading[valid[0]])
    k = np.searchsorted(fix, np.arange(n), side="right") - 1
    return np.where(
        (k >= 0) & finite, heading[np.maximum(k, 0)], np.where(finite, heading[0], np.nan)
    )


def lagged_rows(time_s: np.ndarray, lag_s: float, chapter: np.ndarray | None = None) -> np.ndarray:
    """For each row, the last row of its chapter at or before ``time - lag_s`` (the row itself
    when the chapter started less than ``lag_s`` ago: it clamps to the chapter's first row)."""
    t = np.asarray(time_s, dtype=np.float64)
    n = t.size
    groups = np.zeros(n, dtype=np.int64) if chapter is None else np.asarray(chapter)
    out = np.arange(n)
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        tg = t[rows]
        ok = np.isfinite(tg)
        if not ok.any():
            continue
        tv = np.maximum.accumulate(np.where(ok, tg, -np.inf))
        j = np.searchsorted(tv, tg - lag_s, side="right") - 1
        j = np.clip(j, 0, rows.size - 1)
        out[rows[ok]] = rows[j[ok]]
    return out


@dataclass(frozen=True)
class RenderPlan:
    """Per-row inputs of the two renders of a recording (map metres, radians).

    HERE-style: the matched position and route heading, on ``track``'s paths; rows without a
    match fall back to the raw GPS fix and GPS heading without a route (``here_matched`` False).
    TomTom-like: the raw fix and GPS-track heading of row ``tomtom_row`` (``lag_s`` earlier),
    with the route split at that row's matched position.
    """

    track: RouteTrack
    here_x: np.ndarray
    here_y: np.ndarray
    here_heading_rad: np.ndarray
    here_matched: np.ndarray
    tomtom_row: np.ndarray
    tomtom_x: np.ndarray
    tomtom_y: np.ndarray
    tomtom_heading_rad: np.ndarray
    lag_s: float

    def __len__(self) -> int:
        return int(self.here_x.size)


def plan_renders(
    track: RouteTrack,
    time_s: np.ndarray,
    gps_x: np.ndarray,
    gps_y: np.ndarray,
    *,
    chapter: np.ndarray | None = None,
    lag_s: float = 1.2,
) -> RenderPlan:
    """Work out the HERE-style and TomTom-like render inputs of every row (see
    :class:`RenderPlan`); ``gps_x``/``gps_y`` are the raw held fixes in map metres."""
    mx, my, mh = track.xy_heading()
    gh = gps_track_heading(gps_x, gps_y)
    matched = track.placed & np.isfinite(mx) & np.isfinite(mh)
    here_x = np.where(matched, mx, gps_x)
    here_y = np.where(matched, my, gps_y)
    here_h = np.where(matched, mh, gh)
    j = lagged_rows(time_s, lag_s, chapter)
    return RenderPlan(
        track=track,
        here_x=here_x,
        here_y=here_y,
        here_heading_rad=here_h,
        here_matched=matched,
        tomtom_row=j,
        tomtom_x=np.asarray(gps_x, dtype=np.float64)[j],
        tomtom_y=np.asarray(gps_y, dtype=np.float64)[j],
        tomtom_heading_rad=gh[j],
        lag_s=float(lag_s),
    )


def _route_of(track: RouteTrack, row: int) -> tuple[RoutePath | None, float | None]:
    k = int(track.path_index[row])
    if k < 0:
        return None, None
    return track.paths[k], float(track.s_m[row])


def render_here(
    renderer: MapRenderer, plan: RenderPlan, row: int, out: np.ndarray | None = None
) -> np.ndarray:
    """The HERE-style render of one row of a plan."""
    path, s = _route_of(plan.track, row) if plan.here_matched[row] else (None, None)
    return renderer.render(
        float(plan.here_x[row]),
        float(plan.here_y[row]),
        float(plan.here_heading_rad[row]),
        path,
        s,
        out,
    )


def render_tomtom(
    renderer: MapRenderer, plan: RenderPlan, row: int, out: np.ndarray | None = None
) -> np.ndarray:
    """The TomTom-like render of one row of a plan (the raw GPS view of ``lag_s`` earlier)."""
    j = int(plan.tomtom_row[row])
    path, s = _route_of(plan.track, j)
    return renderer.render(
        float(plan.tomtom_x[row]),
        float(plan.tomtom_y[row]),
        float(plan.tomtom_heading_rad[row]),
        path,
        s,
        out,
    )


def encode_png(image_rgb: np.ndarray, compression: int = 1) -> bytes:
    """PNG bytes of an RGB image. No PNG row filter: renders are flat colours, for which the
    filter search costs 3-4x the time for a few per cent of size (3 ms at 575 px)."""
    params = [
        cv2.IMWRITE_PNG_COMPRESSION,
        compression,
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_NONE,
    ]
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_png(path: str | os.PathLike[str], image_rgb: np.ndarray) -> None:
    """Write an RGB image as PNG (callers wanting atomicity write into a temporary folder)."""
    Path(path).write_bytes(encode_png(image_rgb))
