"""HERE-style and TomTom-like map renders, and the per-route annotation with its files."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from semdrive.maps.annotate import annotate_recording
from semdrive.maps.matching import MapMatcher
from semdrive.maps.render import (
    HERE_STYLE,
    TOMTOM_STYLE,
    MapRenderer,
    RenderConfig,
    gps_track_heading,
    plan_renders,
    render_here,
    render_tomtom,
)
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.route import RouteTrack
from test_features import Tags, line_nodes, load, node_path, road, to_latlon, write_osm


@pytest.fixture
def grid(tmp_path: Path) -> RoadMap:
    """A primary road south-north along x = 0 and residential cross streets every 150 m."""
    nodes: dict[int, tuple[float, float, Tags]] = {}
    main = line_nodes(nodes, 1, (0, -600), (0, 600), step_m=30.0)
    ways = [(10, main, road("primary", 50))]
    for k, y in enumerate(range(-450, 451, 150)):
        centre = next(i for i in main if abs(nodes[i][1] - y) < 1e-6)
        west = line_nodes(nodes, 1000 + 100 * k, (-300, y), (-30, y))
        east = line_nodes(nodes, 5000 + 100 * k, (30, y), (300, y))
        ways.append((100 + k, [*west, centre, *east], road()))
    return load(write_osm(tmp_path / "grid.osm", nodes, ways))


def colour_mask(image: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    return np.all(image == np.asarray(rgb, dtype=np.uint8), axis=2)


def straight_north(rm: RoadMap) -> RouteTrack:
    edges = node_path(rm, [(0, -600), (0, -450), (0, -300), (0, -150), (0, 0), (0, 150), (0, 300)])
    return RouteTrack.from_route(rm, edges, np.array([500.0]))


def test_render_shape_and_sizes(grid: RoadMap) -> None:
    track = straight_north(grid)
    x, y, h = track.xy_heading()
    for size in (575, 96):
        r = MapRenderer(grid, RenderConfig(size_px=size))
        img = r.render(float(x[0]), float(y[0]), float(h[0]), track.paths[0], float(track.s_m[0]))
        assert img.shape == (size, size, 3) and img.dtype == np.uint8
        assert colour_mask(img, HERE_STYLE.future_rgb).any()
        assert colour_mask(img, HERE_STYLE.past_rgb).any()  # type: ignore[arg-type]
        assert colour_mask(img, HERE_STYLE.groups[1].colour_rgb).any()  # residential streets
    # scale: 200 m over 575 px; the car is at y = -100, so the y = -150 street is 50 m behind
    r = MapRenderer(grid, RenderConfig(marker=False))
    img = r.render(float(x[0]), float(y[0]), float(h[0]))
    rows = np.flatnonzero(colour_mask(img, HERE_STYLE.groups[1].colour_rgb)[:, 30])
    rows = rows[rows > 287]
    assert rows.size and abs(rows.mean() - (287.5 + 50 * 575 / 200)) < 2


def test_render_is_heading_up(grid: RoadMap) -> None:
    r = MapRenderer(grid, RenderConfig(marker=False))
    half = 575 // 2
    for pts in (
        [(0, -600), (0, -450), (0, -300), (0, -150), (0, 0)],  # north-bound
        [(0, 600), (0, 450), (0, 300), (0, 150), (0, 0)],  # south-bound
        [(-300, 150), (0, 150), (300, 150)],  # east-bound on a street
    ):
        edges = node_path(grid, pts)
        length = float(grid.edge_length_m[edges].sum())
        track = RouteTrack.from_route(grid, edges, np.array([0.5 * length]))
        x, y, h = track.xy_heading()
        img = r.render(float(x[0]), float(y[0]), float(h[0]), track.paths[0], float(track.s_m[0]))
        future = colour_mask(img, HERE_STYLE.future_rgb)
        past = colour_mask(img, HERE_STYLE.past_rgb)  # type: ignore[arg-type]
        assert future[:half].sum() > 20 * max(future[half + 3 :].sum(), 1)
        assert past[half + 3 :].sum() > 20 * max(past[:half].sum(), 1)
        # and centred: the route runs through the middle column
        cols = np.flatnonzero(future[100])
        assert cols.size and abs(cols.mean() - half) < 3


def test_blank_without_position(grid: RoadMap) -> None:
    r = MapRenderer(grid, RenderConfig(size_px=96))
    img = r.render(math.nan, math.nan, 0.0)
    assert colour_mask(img, HERE_STYLE.background_rgb).all()


def _recording(
    rm: RoadMap, seconds: float = 30.0, speed_mps: float = 10.0, seed: int = 1
) -> pd.DataFrame:
    """10 Hz rows driving north along x = 0 from y = -500, 1 Hz noisy fixes held between."""
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0.0, seconds, 0.1), 1)
    y_true = -500.0 + speed_mps * t
    fix_t = np.floor(t)
    noise = rng.normal(0.0, 3.0, (2, int(fix_t.max()) + 1))
    gx = noise[0][fix_t.astype(int)]
    gy = -500.0 + speed_mps * fix_t + noise[1][fix_t.astype(int)]
    lat, lon = np.array([to_latlon(a, b) for a, b in zip(gx, gy, strict=True)]).T
    return pd.DataFrame(
        {
            "time": t,
            "chapter": 0,
            "frame": np.arange(t.size),
            "gpsLatitude": lat,
            "gpsLongitude": lon,
            "y_true": y_true,
        }
    )


def test_tomtom_render_lags_and_uses_raw_gps(grid: RoadMap) -> None:
    rec = _recording(grid)
    matcher = MapMatcher(grid)
    t = rec["time"].to_numpy()
    result, rows = matcher.match_held_fixes(t, rec["gpsLatitude"], rec["gpsLongitude"])
    track = RouteTrack.from_match(result, rows)
    gx, gy = grid.to_xy(rec["gpsLatitude"].to_numpy(), rec["gpsLongitude"].to_numpy())
    plan = plan_renders(track, t, gx, gy, lag_s=1.2)
    here_r = MapRenderer(grid, RenderConfig(), HERE_STYLE)
    tomtom_r = MapRenderer(grid, RenderConfig(), TOMTOM_STYLE)
    i = 200  # t = 20 s
    j = int(plan.tomtom_row[i])
    assert t[j] <= t[i] - 1.2 + 1e-9 < t[j + 1]
    here = render_here(here_r, plan, i)
    tomtom = render_tomtom(tomtom_r, plan, i)
    assert not np.array_equal(here, tomtom)
    # the TomTom-like render is exactly the drawing at t - lag from the raw fix and GPS heading
    heading = gps_track_heading(gx, gy)
    k = int(track.path_index[j])
    expected = tomtom_r.render(
        float(gx[j]), float(gy[j]), float(heading[j]), track.paths[k], float(track.s_m[j])
    )
    assert np.array_equal(tomtom, expected)
    # and differs from the same drawing at t (it lags)
    now = tomtom_r.render(
        float(gx[i]), float(gy[i]), float(heading[i]), track.paths[k], float(track.s_m[i])
    )
    assert not np.array_equal(tomtom, now)
    # the HERE-style render is the HERE drawing at the matched position of the row itself
    mx, my, mh = track.xy_heading()
    assert np.array_equal(
        here,
        here_r.render(
            float(mx[i]), float(my[i]), float(mh[i]), track.paths[k], float(track.s_m[i])
        ),
    )
    # GPS heading is about north; the matched heading exactly
    assert abs(math.degrees(heading[i]) - 90.0) < 45.0
    assert abs(math.degrees(mh[i]) - 90.0) < 1.0


def test_annotate_recording_writes_drive360_layout(tmp_path: Path, grid: RoadMap) -> None:
    rec = _recording(grid, seconds=12.0)
    rec.loc[[30, 31], ["gpsLatitude", "gpsLongitude"]] = np.nan
    rec.loc[rec.index[-15:], ["gpsLatitude", "gpsLongitude"]] = to_latlon(9000.0, 9000.0)
    rec["chapter"] = np.where(rec["time"] < 6.0, 3, 4)
    matcher = MapMatcher(grid)
    matched = matcher.match_held_fixes(
        rec["time"].to_numpy(), rec["gpsLatitude"], rec["gpsLongitude"]
    )
    out = annotate_recording(
        grid, rec, matched, tmp_path, "route_007", free_flow_kmh_by_way={10: 42.0}
    )
    assert len(out) == len(rec) and out["y_true"].equals(rec["y_true"])
    assert out.attrs["unmatched_rows"] > 0
    assert out["hereFreeFlowSpeed"].iloc[10] == 42.0
    assert out["hereIntersection"].iloc[0] == pytest.approx(50.0, abs=6.0)  # y = -450 street
    assert out["here"].iloc[0] == "route_007/here/image/3/img00000.png"
    assert out["tomtom"].iloc[-1] == f"route_007/tomtom/image/4/img{len(rec) - 1:05d}.png"
    for col in ("here", "tomtom"):
        for rel in out[col]:
            assert (tmp_path / rel).is_file()
    img = cv2.imread(str(tmp_path / out["here"].iloc[50]))
    assert img.shape == (575, 575, 3)
    # no temporary folders left behind
    assert sorted(p.name for p in (tmp_path / "route_007").iterdir()) == ["here", "tomtom"]
    # unmatched rows: NaN features but still an image
    last = out.iloc[-1]
    assert math.isnan(last["hereSpeedLimit"]) and last["hereSegmentOthersHeading"] == ()
