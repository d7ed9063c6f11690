"""HMM map matching on small hand-built maps: recovery, direction, breaks, bad input, 10 Hz."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.sparse.csgraph import dijkstra

from semdrive.maps.match_result import MatchStatus
from semdrive.maps.matching import MapMatcher, MatcherConfig
from semdrive.maps.observations import distinct_fix_rows
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.trace_csv import match_csv
from semdrive.maps.ubodt import Ubodt
from test_roadmap import ORIGIN, OsmBuilder, one_way_block, t_junction


def drive(points_xy: list[tuple[float, float]], speed_mps: float, period_s: float = 1.0):
    """Times and true positions of a constant-speed drive along a polyline."""
    p = np.asarray(points_xy, dtype=float)
    seg = np.hypot(*np.diff(p, axis=0).T)
    s_nodes = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s_nodes[-1] / speed_mps, period_s)
    s = t * speed_mps
    x = np.interp(s, s_nodes, p[:, 0])
    y = np.interp(s, s_nodes, p[:, 1])
    return t, x, y


def noisy(x: np.ndarray, y: np.ndarray, sigma_m: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return x + rng.normal(0, sigma_m, x.size), y + rng.normal(0, sigma_m, y.size)


@pytest.fixture(scope="module")
def junction_map(tmp_path_factory: pytest.TempPathFactory) -> RoadMap:
    return t_junction().load(tmp_path_factory.mktemp("maps") / "t.osm")


@pytest.fixture(scope="module")
def junction_matcher(junction_map: RoadMap) -> MapMatcher:
    return MapMatcher(junction_map)


def test_ubodt_matches_dijkstra(junction_map: RoadMap) -> None:
    table = Ubodt(junction_map, delta_m=250.0)
    full = dijkstra(junction_map.graph, directed=True)
    src, dst = np.meshgrid(np.arange(junction_map.n_nodes), np.arange(junction_map.n_nodes))
    dist, _ = table.lookup(src.ravel(), dst.ravel())
    want = full[src.ravel(), dst.ravel()]
    within = want <= 250.0
    assert np.allclose(dist[within], want[within], atol=1e-3)
    assert np.isinf(dist[~within]).all()
    for s, d in zip(src.ravel()[within][:20], dst.ravel()[within][:20], strict=True):
        assert table.lookup_one(int(s), int(d))[0] == pytest.approx(full[s, d], abs=1e-3)


def test_noisy_turn_is_recovered(junction_matcher: MapMatcher) -> None:
    rm = junction_matcher.road_map
    t, x, y = drive([(0, 0), (200, 0), (200, -200)], speed_mps=10.0)
    nx, ny = noisy(x, y, 4.0, seed=1)
    r = junction_matcher.match_xy(t, nx, ny)
    true_way = np.where(x < 199.5, 100, 200)
    near_turn = np.hypot(x - 200, y) < 15
    ok = (r.osm_way_id == true_way) | near_turn
    assert ok.mean() >= 0.95
    assert r.matched.mean() > 0.9 and not r.break_before.any()
    assert len(r.routes) == 1
    ways = rm.edge_way_id[r.routes[0].edges]
    assert ways[0] == 100 and ways[-1] == 200 and len(ways) == 2
    err = np.hypot(r.matched_x - x, r.matched_y - y)
    assert np.nanmedian(err) < 3.0
    # lat/lon output agrees with the metric one
    lat, lon = rm.to_latlon(r.matched_x, r.matched_y)
    assert np.allclose(lat, r.matched_lat) and np.allclose(lon, r.matched_lon)
    assert np.allclose(r.distance_m, np.hypot(nx - r.matched_x, ny - r.matched_y))
    # headings follow the driving direction: east, then south
    east = x < 150
    assert np.allclose(r.heading_rad[east & r.matched], 0.0, atol=0.05)


def test_match_from_latlon_equals_xy(junction_matcher: MapMatcher) -> None:
    rm = junction_matcher.road_map
    t, x, y = drive([(0, 0), (400, 0)], speed_mps=12.0)
    lat, lon = rm.to_latlon(x, y + 2.0)
    r = junction_matcher.match(t, lat, lon)
    assert (r.osm_way_id == 100).all()
    assert np.allclose(r.matched_y, 0.0, atol=0.05)


def test_one_way_is_respected(tmp_path: Path) -> None:
    rm = one_way_block().load(tmp_path / "block.osm")
    m = MapMatcher(rm)
    # against the one-way (x 300 -> 0 on y = 0): the two-way road 30 m away must win
    t, x, y = drive([(290, 0), (10, 0)], speed_mps=12.0)
    nx, ny = noisy(x, y, 3.0, seed=2)
    r = m.match_xy(t, nx, ny)
    assert (r.osm_way_id == 10).mean() < 0.1
    assert (r.osm_way_id == 20).mean() > 0.8
    # with the one-way: it is matched
    t, x, y = drive([(10, 0), (290, 0)], speed_mps=12.0)
    nx, ny = noisy(x, y, 3.0, seed=3)
    r = m.match_xy(t, nx, ny)
    assert (r.osm_way_id == 10).mean() > 0.95


def test_break_restarts_chain(tmp_path: Path) -> None:
    b = OsmBuilder()
    b.node(1, 0, 0).node(2, 300, 0).node(3, 0, 1000).node(4, 300, 1000)
    b.way(1, [1, 2], highway="residential").way(2, [3, 4], highway="residential")
    rm = b.load(tmp_path / "two.osm")
    m = MapMatcher(rm)
    t1, x1, y1 = drive([(0, 0), (300, 0)], speed_mps=10.0)
    t2, x2, y2 = drive([(0, 1000), (300, 1000)], speed_mps=10.0)
    t = np.concatenate([t1, t1[-1] + 1 + t2])
    x = np.concatenate([x1, x2])
    y = np.concatenate([y1, y2])
    r = m.match_xy(t, x, y)
    assert r.matched.all()
    assert len(r.routes) == 2
    assert np.flatnonzero(r.break_before).tolist() == [t1.size]
    assert (r.chain[: t1.size] == 0).all() and (r.chain[t1.size :] == 1).all()
    assert (r.osm_way_id[: t1.size] == 1).all() and (r.osm_way_id[t1.size :] == 2).all()
    # a long time gap on one road also restarts (no route across it)
    tg = np.concatenate([t1[:10], t1[10:] + 500.0])
    rg = m.match_xy(tg, x1, y1)
    assert np.flatnonzero(rg.break_before).tolist() == [10]


def test_outlier_and_gap(junction_matcher: MapMatcher) -> None:
    t, x, y = drive([(0, 0), (400, 0)], speed_mps=10.0)
    ox, oy = noisy(x, y, 2.0, seed=4)
    oy[20] = -35.0  # an urban outlier next to the side road
    ox[20] = 200.0
    keep = np.ones(t.size, dtype=bool)
    keep[25:32] = False  # a 8 s gap
    r = junction_matcher.match_xy(t[keep], ox[keep], oy[keep])
    assert not r.break_before.any() and len(r.routes) == 1
    assert r.outlier[20] and r.status[20] == MatchStatus.INTERPOLATED
    assert (r.osm_way_id == 100).all()
    assert abs(r.matched_x[20] - x[20]) < 5.0 and abs(r.matched_y[20]) < 0.1


def test_bad_inputs(junction_matcher: MapMatcher) -> None:
    m = junction_matcher
    empty = m.match(np.array([]), np.array([]), np.array([]))
    assert len(empty) == 0 and empty.routes == [] and empty.route_edges.size == 0
    rows = empty.interpolate(np.array([0.0, 1.0]))
    assert (rows.status == MatchStatus.UNMATCHED).all()
    one = m.match_xy(np.array([5.0]), np.array([120.0]), np.array([2.0]))
    assert one.matched.all() and one.osm_way_id[0] == 100
    far = m.match_xy(np.array([0.0, 1.0]), np.array([5000.0, 5010.0]), np.array([0.0, 0.0]))
    assert (far.status == MatchStatus.UNMATCHED).all() and far.routes == []
    assert np.isnan(far.matched_lat).all() and (far.osm_way_id == -1).all()
    t, x, y = drive([(0, 0), (400, 0)], speed_mps=10.0)
    x = x.copy()
    t = t.copy()
    x[5] = np.nan  # NaN row
    t[10] = t[9]  # repeated timestamp
    t[15] = t[12]  # backward timestamp
    t[18] = np.nan
    r = m.match_xy(t, x, y)
    bad = [5, 10, 15, 18]
    assert (r.status[bad] == MatchStatus.INVALID).all()
    assert np.isnan(r.matched_x[bad]).all()
    good = np.setdiff1d(np.arange(t.size), bad)
    assert (r.status[good] == MatchStatus.MATCHED).all()
    with pytest.raises(ValueError, match="one length"):
        m.match(np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="stationary"):
        m.match_xy(t, x, y, stationary=np.zeros(2, dtype=bool))


def test_standing_car_holds_position(junction_matcher: MapMatcher) -> None:
    # drive east, stand 8 m before the junction for 30 s, then turn south
    t1, x1, y1 = drive([(0, 0), (192, 0)], speed_mps=10.0)
    stand_t = t1[-1] + 1 + np.arange(30.0)
    t2, x2, y2 = drive([(192, 0), (200, 0), (200, -150)], speed_mps=8.0)
    t = np.concatenate([t1, stand_t, stand_t[-1] + 1 + t2])
    x = np.concatenate([x1, np.full(30, 192.0), x2])
    y = np.concatenate([y1, np.zeros(30), y2])
    nx, ny = noisy(x, y, 5.0, seed=5)
    for hint in (None, np.r_[np.zeros(t1.size), np.ones(30), np.zeros(t2.size)].astype(bool)):
        r = junction_matcher.match_xy(t, nx, ny, stationary=hint)
        standing = slice(t1.size, t1.size + 30)
        assert r.standing[standing].mean() > 0.8
        assert (r.osm_way_id[standing] == 100).all()
        core = slice(t1.size + 3, t1.size + 27)  # the detector may miss the first and last fixes
        assert np.ptp(r.matched_x[core]) < 1.0
        assert abs(np.median(r.matched_x[standing]) - 192.0) < 4.0
        assert len(r.routes) == 1


def test_interpolation_to_10hz(junction_matcher: MapMatcher) -> None:
    rm = junction_matcher.road_map
    t10 = np.arange(0.0, 30.0, 0.1)
    x10 = 20.0 + 10.0 * t10  # 10 m/s east on the main road
    y10 = np.zeros_like(t10)
    fix = np.floor(t10 + 1e-9)  # the 1 Hz fix, held for ten rows
    fx, fy = noisy(20.0 + 10.0 * np.unique(fix), np.zeros(np.unique(fix).size), 3.0, seed=6)
    held_x = fx[np.searchsorted(np.unique(fix), fix)]
    held_y = fy[np.searchsorted(np.unique(fix), fix)]
    lat, lon = rm.to_latlon(held_x, held_y)
    assert distinct_fix_rows(lat, lon).size == 30
    result, rows = junction_matcher.match_held_fixes(t10, lat, lon)
    assert len(result) == 30 and len(rows) == t10.size
    assert (rows.status == MatchStatus.MATCHED).all()
    assert (rows.osm_way_id == 100).all()
    assert (np.diff(rows.route_position_m) >= -1e-9).all()  # monotone along the route
    err = np.hypot(rows.matched_x - x10, rows.matched_y - y10)
    assert np.median(err) < 2.5
    # rows between fixes are interpolated by time, not held
    assert np.ptp(rows.matched_x[:10]) > 5.0
    # outside the matched span: unmatched, except the hold after the last fix
    out = result.interpolate(np.array([-5.0, 29.5, 31.5]))
    assert out.status.tolist() == [
        MatchStatus.UNMATCHED,
        MatchStatus.MATCHED,
        MatchStatus.UNMATCHED,
    ]
    xy = rm.to_xy(rows.matched_lat, rows.matched_lon)
    assert np.allclose(xy[0], rows.matched_x, atol=1e-6)


def _write_trace(path: Path, rm: RoadMap, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    lat, lon = rm.to_latlon(x, y)
    pd.DataFrame({"time": t, "lat": lat, "lon": lon, "speed": 36.0}).to_csv(path, index=False)


def test_match_csv_file_and_folder(tmp_path: Path) -> None:
    osm = t_junction().write(tmp_path / "t.osm")
    rm = RoadMap.from_osm(osm, origin_latlon=ORIGIN)
    t, x, y = drive([(0, 0), (200, 0), (200, -200)], speed_mps=10.0)
    nx, ny = noisy(x, y, 3.0, seed=7)
    nx[3] = 5000.0  # one fix far off the map
    _write_trace(tmp_path / "trace.csv", rm, t, nx, ny)
    out = tmp_path / "out" / "matched.csv"
    written = match_csv(osm, tmp_path / "trace.csv", out)
    assert list(written) == [out]
    df = pd.read_csv(out)
    assert list(df.columns[:4]) == ["time", "lat", "lon", "speed"]
    assert {"matched_lat", "matched_lon", "osm_way_id", "match_status"} <= set(df.columns)
    assert len(df) == t.size
    assert set(df["osm_way_id"].dropna().astype(int)) == {100, 200}
    assert df.loc[3, "match_status"] == "interpolated"  # inside the chain, placed by time
    assert df["matched_lat"].notna().all()
    # a folder of traces -> a folder of outputs, the map loaded once
    folder = tmp_path / "traces"
    folder.mkdir()
    _write_trace(folder / "a.csv", rm, t, nx, ny)
    far_lat, far_lon = rm.to_latlon(np.full(3, 9000.0), np.zeros(3))
    pd.DataFrame({"time": [0, 1, 2], "lat": far_lat, "lon": far_lon}).to_csv(
        folder / "b.csv", index=False
    )
    written = match_csv(osm, folder, tmp_path / "outdir")
    assert sorted(p.name for p in written) == ["a.csv", "b.csv"]
    assert written[tmp_path / "outdir" / "b.csv"]["unmatched"] == 3
    b = pd.read_csv(tmp_path / "outdir" / "b.csv")
    assert b["matched_lat"].isna().all() and b["osm_way_id"].isna().all()
    assert (b["match_status"] == "unmatched").all()
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"t": [0.0], "x": [1.0]}).to_csv(bad, index=False)
    with pytest.raises(ValueError, match="columns"):
        match_csv(osm, bad, tmp_path / "bad_out.csv")


def test_rows_without_a_fix_are_never_matched(tmp_path: Path) -> None:
    """NaN or text GPS rows are interpolated along the route (status ``interpolated``) or
    ``invalid``, counted; a trace with no usable fix at all is an error naming the file."""
    osm = t_junction().write(tmp_path / "t.osm")
    rm = RoadMap.from_osm(osm, origin_latlon=ORIGIN)
    t, x, y = drive([(0, 0), (200, 0)], speed_mps=10.0)
    lat, lon = rm.to_latlon(x, y)
    frame = pd.DataFrame({"time": t, "lat": lat.astype(object), "lon": lon})
    frame.loc[5, "lat"] = np.nan
    frame.loc[8, "lat"] = "no fix"
    frame.loc[len(frame) - 1, "lon"] = np.nan  # after the last fix: nothing to place it on
    frame.to_csv(tmp_path / "gaps.csv", index=False)
    written = match_csv(osm, tmp_path / "gaps.csv", tmp_path / "gaps_out.csv")
    out = pd.read_csv(tmp_path / "gaps_out.csv")
    assert out.loc[5, "match_status"] == "interpolated"
    assert out.loc[8, "match_status"] == "interpolated"
    assert np.isfinite(out.loc[[5, 8], "matched_lat"]).all()
    assert out.loc[len(out) - 1, "match_status"] in ("interpolated", "invalid")
    counts = written[tmp_path / "gaps_out.csv"]
    assert sum(counts.values()) == len(frame)
    assert counts["matched"] == len(frame) - 3
    assert counts["interpolated"] + counts["invalid"] == 3

    pd.DataFrame({"time": [0, 1, 2], "lat": [np.nan] * 3, "lon": ["x", "y", "z"]}).to_csv(
        tmp_path / "nan.csv", index=False
    )
    with pytest.raises(ValueError, match=r"nan\.csv: no usable GPS fix in 3 rows"):
        match_csv(osm, tmp_path / "nan.csv", tmp_path / "nan_out.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match=r"empty\.csv: not a readable CSV"):
        match_csv(osm, tmp_path / "empty.csv", tmp_path / "empty_out.csv")


def test_recording_columns_10hz(tmp_path: Path) -> None:
    """Embedded recordings: 10 Hz rows, ``gpsLatitude``/``gpsLongitude`` hold the 1 Hz fix."""
    osm = t_junction().write(tmp_path / "t.osm")
    rm = RoadMap.from_osm(osm, origin_latlon=ORIGIN)
    t10 = np.arange(0.0, 20.0, 0.1)
    fix_t = np.floor(t10 + 1e-9)
    lat, lon = rm.to_latlon(30.0 + 10.0 * fix_t, np.full(t10.size, 1.5))
    pd.DataFrame({"time": t10, "gpsLatitude": lat, "gpsLongitude": lon}).to_csv(
        tmp_path / "rec.csv", index=False
    )
    match_csv(osm, tmp_path / "rec.csv", tmp_path / "rec_out.csv")
    df = pd.read_csv(tmp_path / "rec_out.csv")
    x, _ = rm.to_xy(df["matched_lat"].to_numpy(), df["matched_lon"].to_numpy())
    inside = t10 <= 19.0
    assert np.allclose(x[inside], 30.0 + 10.0 * t10[inside], atol=1.0)
    assert (df["osm_way_id"] == 100).all()


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        MatcherConfig(sigma_z_m=0.0)
    with pytest.raises(ValueError):
        MatcherConfig(max_candidates=0)
    assert MatcherConfig().sigma_z_m == pytest.approx(4.07)
    assert math.isfinite(MatcherConfig().beta_m)
