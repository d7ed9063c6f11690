"""The here* semantic map features on small hand-built OSM maps with known answers."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyproj
import pytest

from semdrive.maps.annotate import annotate_csv
from semdrive.maps.features import (
    FEATURE_COLUMNS,
    FeatureExtractor,
    read_roundabout_way_ids,
    turn_number,
)
from semdrive.maps.matching import MapMatcher
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.route import RouteTrack, wrap_deg
from semdrive.recording.reader import parse_heading_list
from semdrive.recording.schema import HERE_COLUMNS

ORIGIN_LAT, ORIGIN_LON = 60.20, 24.90

Tags = dict[str, str]


_TO_WGS84 = pyproj.Transformer.from_crs(
    f"+proj=tmerc +lat_0={ORIGIN_LAT} +lon_0={ORIGIN_LON} +k=1 +ellps=WGS84 +units=m",
    4326,
    always_xy=True,
)


def to_latlon(x: float, y: float) -> tuple[float, float]:
    """Local metres (x east, y north, true to scale) around the test origin -> WGS84 degrees."""
    lon, lat = _TO_WGS84.transform(x, y)
    return float(lat), float(lon)


def write_osm(
    path: Path,
    nodes: dict[int, tuple[float, float, Tags]],
    ways: list[tuple[int, list[int], Tags]],
) -> Path:
    """Write a small OSM XML file from nodes in local metres."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">']
    for nid, (x, y, tags) in nodes.items():
        lat, lon = to_latlon(x, y)
        body = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        lines.append(f'<node id="{nid}" version="1" lat="{lat:.9f}" lon="{lon:.9f}">{body}</node>')
    for wid, refs, tags in ways:
        body = "".join(f'<nd ref="{r}"/>' for r in refs)
        body += "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        lines.append(f'<way id="{wid}" version="1">{body}</way>')
    lines.append("</osm>")
    path.write_text("\n".join(lines) + "\n")
    return path


def line_nodes(
    nodes: dict[int, tuple[float, float, Tags]],
    first_id: int,
    a: tuple[float, float],
    b: tuple[float, float],
    step_m: float = 20.0,
) -> list[int]:
    """Add evenly spaced nodes from a to b (both ends included); returns their ids."""
    n = max(1, round(math.dist(a, b) / step_m))
    ids = []
    for i in range(n + 1):
        t = i / n
        nid = first_id + i
        nodes.setdefault(nid, (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), {}))
        ids.append(nid)
    return ids


def road(highway: str = "residential", maxspeed: int = 50, **extra: str) -> Tags:
    return {"highway": highway, "maxspeed": str(maxspeed), **extra}


def route_through(rm: RoadMap, xy_path: list[tuple[float, float]]) -> np.ndarray:
    """Directed edges of the route visiting the given graph-node positions in order."""
    nodes = [int(np.argmin(np.hypot(rm.node_x - x, rm.node_y - y))) for x, y in xy_path]
    edges = []
    for u, v in itertools.pairwise(nodes):
        e = int(rm.edge_between(u, v))
        assert e >= 0, f"no edge from node {u} to node {v}"
        edges.append(e)
    return np.asarray(edges)


def features_at(
    rm: RoadMap, edges: np.ndarray, positions_m: list[float], **kw: object
) -> pd.DataFrame:
    track = RouteTrack.from_route(rm, edges, np.asarray(positions_m, dtype=float))
    return FeatureExtractor(rm, **kw).compute(track)  # type: ignore[arg-type]


def local_xy(rm: RoadMap, x: float, y: float) -> tuple[float, float]:
    """Test-local metres -> the road map's own projection."""
    mx, my = rm.to_xy(*to_latlon(x, y))
    return float(mx), float(my)


def load(path: Path) -> RoadMap:
    return RoadMap.from_osm(path)


def node_path(rm: RoadMap, pts: list[tuple[float, float]]) -> np.ndarray:
    return route_through(rm, [local_xy(rm, x, y) for x, y in pts])


# ---------------------------------------------------------------------- maps
@pytest.fixture
def t_junction(tmp_path: Path) -> RoadMap:
    """Main road west-east through (0, 0), a side road from (0, 0) south to (0, -200)."""
    nodes: dict[int, tuple[float, float, Tags]] = {}
    west = line_nodes(nodes, 100, (-300, 0), (0, 0))
    nodes[1] = nodes.pop(west[-1])
    west[-1] = 1
    east = [1, *line_nodes(nodes, 200, (20, 0), (300, 0))]
    south = [1, *line_nodes(nodes, 300, (0, -20), (0, -200))]
    ways = [(10, west + east[1:], road("secondary", 50)), (11, south, road())]
    return load(write_osm(tmp_path / "t.osm", nodes, ways))


@pytest.fixture
def four_way(tmp_path: Path) -> RoadMap:
    """Arms of 200 m to the north, south, east and west of (0, 0)."""
    nodes: dict[int, tuple[float, float, Tags]] = {1: (0.0, 0.0, {})}
    ways = []
    for k, (dx, dy) in enumerate(((0, 1), (0, -1), (1, 0), (-1, 0))):
        ids = [1, *line_nodes(nodes, 100 * (k + 1), (20 * dx, 20 * dy), (200 * dx, 200 * dy))]
        ways.append((10 + k, ids, road()))
    return load(write_osm(tmp_path / "four.osm", nodes, ways))


# ---------------------------------------------------------------------- tests
def test_columns_match_the_schema(four_way: RoadMap) -> None:
    assert set(FEATURE_COLUMNS) == set(HERE_COLUMNS)
    edges = node_path(four_way, [(0, -200), (0, 0), (0, 200)])
    df = features_at(four_way, edges, [10.0])
    assert tuple(df.columns) == FEATURE_COLUMNS


def test_turn_number_convention() -> None:
    # exits counted counter-clockwise from the entry road: right 1, straight 2, left 3
    assert turn_number(-90.0, np.array([0.0, 90.0])) == 1
    assert turn_number(0.0, np.array([-90.0, 90.0])) == 2
    assert turn_number(90.0, np.array([-90.0, 0.0])) == 3
    assert turn_number(170.0, np.array([]), u_turn=True) == 0


@pytest.mark.parametrize(
    ("exit_xy", "number", "exit_deg", "others"),
    [
        ((200, 0), 1, -90.0, (0.0, 90.0)),  # right
        ((0, 200), 2, 0.0, (-90.0, 90.0)),  # straight
        ((-200, 0), 3, 90.0, (-90.0, 0.0)),  # left
    ],
)
def test_four_way_turn_numbers(
    four_way: RoadMap,
    exit_xy: tuple[float, float],
    number: int,
    exit_deg: float,
    others: tuple[float, ...],
) -> None:
    edges = node_path(four_way, [(0, -200), (0, 0), exit_xy])
    df = features_at(four_way, edges, [120.0, 199.0])
    assert df["hereIntersection"].tolist() == pytest.approx([80.0, 1.0], abs=0.5)
    assert (df["hereTurnNumber"] == number).all()
    assert df["hereSegmentExitHeading"].tolist() == pytest.approx([exit_deg] * 2, abs=0.5)
    assert df["hereSegmentOthersHeading"].iloc[0] == pytest.approx(others, abs=0.5)
    assert df["hereSegmentEntryHeading"].tolist() == pytest.approx([0.0, 0.0], abs=0.5)
    assert abs(wrap_deg(df["hereCurrentHeading"].iloc[0])) < 0.5  # north-bound: bearing 0
    # once through the junction, no intersection ahead on this map: the category 4/5 are NaN
    after = features_at(four_way, edges, [230.0])
    assert np.isnan(after["hereIntersection"].iloc[0])
    assert np.isnan(after["hereTurnNumber"].iloc[0])
    assert after["hereMmIntersection"].iloc[0] == pytest.approx(-30.0, abs=0.5)


def test_t_junction_matched_from_gps(t_junction: RoadMap) -> None:
    """A noisy 1 Hz trace west -> junction -> south, through the real matcher."""
    rm = t_junction
    rng = np.random.default_rng(3)
    # truth: along x from -280 to 0 then south to -180, at 10 m/s
    s = np.arange(0.0, 460.0, 10.0)
    x = np.where(s <= 280, -280 + s, 0.0)
    y = np.where(s <= 280, 0.0, -(s - 280))
    lat, lon = np.array([to_latlon(a, b) for a, b in zip(x, y, strict=True)]).T
    noise = rng.normal(0, 1.5e-5, (2, s.size))
    matcher = MapMatcher(rm)
    result, rows = matcher.match_held_fixes(s / 10.0, lat + noise[0] * 0.5, lon + noise[1])
    track = RouteTrack.from_match(result, rows)
    df = FeatureExtractor(rm).compute(track)
    # at the fix 100 m before the junction (s = 180)
    i = int(np.flatnonzero(s == 180)[0])
    assert df["hereIntersection"].iloc[i] == pytest.approx(100.0, abs=6.0)
    assert df["hereTurnNumber"].iloc[i] == 1  # right turn: first exit counter-clockwise
    assert df["hereSegmentExitHeading"].iloc[i] == pytest.approx(-90.0, abs=2.0)
    assert df["hereSegmentOthersHeading"].iloc[i] == pytest.approx((0.0,), abs=2.0)
    assert df["hereSpeedLimit"].iloc[i] == 50.0
    # on the side road: no intersection ahead
    j = int(np.flatnonzero(s == 400)[0])
    assert np.isnan(df["hereIntersection"].iloc[j])
    assert df["hereMmIntersection"].iloc[j] == pytest.approx(-120.0, abs=6.0)


def test_t_junction_from_the_stem(t_junction: RoadMap) -> None:
    rm = t_junction
    left = features_at(rm, node_path(rm, [(0, -200), (0, 0), (-300, 0)]), [150.0])
    right = features_at(rm, node_path(rm, [(0, -200), (0, 0), (300, 0)]), [150.0])
    assert left["hereTurnNumber"].iloc[0] == 2 and right["hereTurnNumber"].iloc[0] == 1
    assert left["hereSegmentExitHeading"].iloc[0] == pytest.approx(90.0, abs=0.5)
    assert right["hereSegmentExitHeading"].iloc[0] == pytest.approx(-90.0, abs=0.5)


def test_one_way_arm_is_not_an_exit(tmp_path: Path) -> None:
    """The east arm is one-way towards the junction: not an exit, and not a way to go."""
    nodes: dict[int, tuple[float, float, Tags]] = {1: (0.0, 0.0, {})}
    north = [1, *line_nodes(nodes, 100, (0, 20), (0, 200))]
    south = [1, *line_nodes(nodes, 200, (0, -20), (0, -200))]
    west = [1, *line_nodes(nodes, 300, (-20, 0), (-200, 0))]
    east = list(reversed([1, *line_nodes(nodes, 400, (20, 0), (200, 0))]))  # drawn east -> centre
    ways = [
        (10, north, road()),
        (11, south, road()),
        (12, west, road()),
        (13, east, road(oneway="yes")),
    ]
    rm = load(write_osm(tmp_path / "oneway.osm", nodes, ways))
    assert rm.edge_oneway[rm.edge_way_id == 13].all()
    assert (rm.edge_way_id == 13).sum() == 1  # one direction only
    df = features_at(rm, node_path(rm, [(0, -200), (0, 0), (-200, 0)]), [100.0])
    assert df["hereTurnNumber"].iloc[0] == 2  # straight is 1st, left 2nd: east is no exit
    assert df["hereSegmentOthersHeading"].iloc[0] == pytest.approx((0.0,), abs=0.5)
    # the one-way street itself, driven the legal way
    df = features_at(rm, node_path(rm, [(200, 0), (0, 0), (0, 200)]), [100.0])
    assert df["hereIntersection"].iloc[0] == pytest.approx(100.0, abs=0.5)
    assert df["hereTurnNumber"].iloc[0] == 1  # west-bound, north is the right turn
    assert df["hereSegmentExitHeading"].iloc[0] == pytest.approx(-90.0, abs=0.5)
    assert df["hereSegmentOthersHeading"].iloc[0] == pytest.approx((0.0, 90.0), abs=0.5)


def test_roundabout_exits_counted_around_the_ring(tmp_path: Path) -> None:
    """A counter-clockwise ring of radius 20 m with arms to the E, N, W and S."""
    radius = 20.0
    nodes: dict[int, tuple[float, float, Tags]] = {}
    ring = []
    for k in range(36):  # every 10 degrees, counter-clockwise from the south
        a = math.radians(-90 + 10 * k)
        nodes[1 + k] = (radius * math.cos(a), radius * math.sin(a), {})
        ring.append(1 + k)
    ring.append(1)
    arm_at = {"S": 1, "E": 10, "N": 19, "W": 28}
    ways = [(10, ring, {"highway": "primary", "junction": "roundabout", "maxspeed": "50"})]
    for k, (name, (dx, dy)) in enumerate(
        {"S": (0, -1), "E": (1, 0), "N": (0, 1), "W": (-1, 0)}.items()
    ):
        ids = line_nodes(nodes, 100 * (k + 1), (40 * dx, 40 * dy), (240 * dx, 240 * dy))
        ways.append((20 + k, [arm_at[name], *ids], road("primary", 50)))
    path = write_osm(tmp_path / "roundabout.osm", nodes, ways)
    rm = load(path)
    assert read_roundabout_way_ids(path).tolist() == [10]
    # enter from the south, leave to the north: the 2nd exit
    s_, e_, n_, w_ = (0, -20), (20, 0), (0, 20), (-20, 0)
    edges = node_path(rm, [(0, -240), s_, e_, n_, (0, 240)])
    arm = float(rm.edge_length_m[edges[0]])
    before = features_at(rm, edges, [arm - 50.0]).iloc[0]
    assert before["hereIntersection"] == pytest.approx(50.0, abs=0.5)
    assert before["hereTurnNumber"] == 2
    assert before["hereSegmentExitHeading"] == pytest.approx(0.0, abs=3.0)
    others = sorted(abs(v) for v in before["hereSegmentOthersHeading"])  # E, W and back S
    assert others == pytest.approx([90.0, 90.0, 180.0], abs=3.0)
    # the 3rd exit (west); just before the north node the next exit is the north one (1st from
    # there) and ours the 2nd
    west = node_path(rm, [(0, -240), s_, e_, n_, w_, (-240, 0)])
    df = features_at(rm, west, [arm - 50.0, arm + math.pi * radius - 2.0])
    assert df["hereTurnNumber"].tolist() == [3, 2]
    assert df["hereSegmentExitHeading"].iloc[0] == pytest.approx(90.0, abs=3.0)
    assert df["hereCurvature"].iloc[1] == pytest.approx(1.0 / radius, rel=0.1)
    # the first exit (east)
    east = features_at(rm, node_path(rm, [(0, -240), s_, e_, (240, 0)]), [arm - 50.0])
    assert east["hereTurnNumber"].iloc[0] == 1
    assert east["hereSegmentExitHeading"].iloc[0] == pytest.approx(-90.0, abs=3.0)
    # without the ring information, every ring node is a junction of its own
    plain = features_at(rm, edges, [arm - 50.0], roundabout_way_ids=np.zeros(0, dtype=np.int64))
    assert plain["hereTurnNumber"].iloc[0] == 1  # right onto the ring


def test_curvature_of_a_known_radius_and_free_flow(tmp_path: Path) -> None:
    radius = 80.0
    nodes: dict[int, tuple[float, float, Tags]] = {}
    ids = line_nodes(nodes, 1, (-300, -radius), (0, -radius))
    k0 = 1000
    arc = []
    for k in range(1, 37):  # a half circle to the left, every 5 degrees (~7 m)
        a = math.radians(-90 + 5 * k)
        nodes[k0 + k] = (radius * math.cos(a), radius * math.sin(a), {})
        arc.append(k0 + k)
    back = line_nodes(nodes, 2000, (0, radius), (-300, radius))
    ways = [(10, ids + arc + back[1:], road("secondary", 80))]
    rm = load(write_osm(tmp_path / "curve.osm", nodes, ways))
    edges = node_path(rm, [(-300, -radius), (-300, radius)])
    mid = 300.0 + 0.5 * math.pi * radius
    df = features_at(rm, edges, [100.0, mid])
    assert df["hereCurvature"].iloc[0] == pytest.approx(0.0, abs=1e-4)
    assert df["hereCurvature"].iloc[1] == pytest.approx(1.0 / radius, rel=0.1)
    # free flow from geometry: sqrt(a_lat * R) with a_lat = 2 m/s^2, below the 80 km/h limit
    v = math.sqrt(2.0 * radius) * 3.6
    assert df["hereFreeFlowSpeed"].iloc[1] == pytest.approx(v, rel=0.1)
    assert df["hereFreeFlowSpeed"].iloc[0] == pytest.approx(80.0)
    # left-hand bend: the route heading turns counter-clockwise (positive)
    assert df["here50mHeading"].iloc[1] > 20.0
    # the probe table wins where it has the way
    probed = features_at(rm, edges, [100.0, mid], free_flow_kmh_by_way={10: 61.5})
    assert probed["hereFreeFlowSpeed"].tolist() == [61.5, 61.5]


def test_signal_crossing_yield_and_speed_limits(tmp_path: Path) -> None:
    """A straight road west-east with features at known distances and a junction at x = 600."""
    nodes: dict[int, tuple[float, float, Tags]] = {}
    main = line_nodes(nodes, 1, (0, 0), (1000, 0), step_m=10.0)
    at = {round(nodes[i][0]): i for i in main}
    nodes[at[150]] = (150.0, 0.0, {"highway": "crossing", "crossing": "zebra"})
    nodes[at[300]] = (300.0, 0.0, {"highway": "traffic_signals"})
    nodes[at[500]] = (500.0, 0.0, {"highway": "give_way", "direction": "backward"})
    nodes[at[590]] = (590.0, 0.0, {"highway": "give_way"})  # no direction: towards x = 600
    nodes[9001] = (400.0, 2.0, {"highway": "crossing"})  # off-road, 2 m from the road
    nodes[9002] = (450.0, 10.0, {"highway": "crossing"})  # off-road, too far
    side = [at[600], *line_nodes(nodes, 5000, (600, -20), (600, -200))]
    first = main[: main.index(at[700]) + 1]
    second = main[main.index(at[700]) :]
    ways = [
        (10, first, road("secondary", 50)),
        (11, second, road("secondary", 80)),
        (12, side, road()),
    ]
    rm = load(write_osm(tmp_path / "features.osm", nodes, ways))
    east = node_path(rm, [(0, 0), (600, 0), (700, 0), (1000, 0)])
    df = features_at(rm, east, [0.0, 100.0, 200.0, 350.0, 420.0, 560.0, 650.0])
    assert math.isnan(df["hereSignal"].iloc[0])  # 300 m: beyond the 250 m cap
    assert df["hereSignal"].iloc[1] == pytest.approx(200.0, abs=0.01)
    assert df["herePedestrian"].iloc[1] == pytest.approx(50.0, abs=0.01)
    assert df["herePedestrian"].iloc[2] == pytest.approx(200.0, abs=0.1)  # the off-road one
    assert df["herePedestrian"].iloc[3] == pytest.approx(50.0, abs=0.1)
    assert math.isnan(df["hereSignal"].iloc[3])  # passed
    assert math.isnan(df["herePedestrian"].iloc[4])  # the one 10 m off the road does not count
    # the backward give-way at 500 is not for us; the one at 590 faces the junction
    assert df["hereYield"].iloc[3] == pytest.approx(240.0, abs=0.01)
    assert df["hereIntersection"].iloc[5] == pytest.approx(40.0, abs=0.01)
    assert math.isnan(df["hereYield"].iloc[6])
    # speed limits: 50 up to x = 700, then 80
    assert df["hereSpeedLimit"].tolist()[:2] == [50.0, 50.0]
    assert df["hereSpeedLimit_2"].iloc[1] == 50.0  # change is 600 m ahead: none within 250 m
    assert df["hereSpeedLimit_2"].iloc[5] == 80.0
    assert df["hereSpeedLimit"].iloc[6] == 50.0 and df["hereSpeedLimit_2"].iloc[6] == 80.0
    # west-bound: the backward give-way applies, the one at 590 does not (it faces away)
    west = node_path(rm, [(1000, 0), (700, 0), (600, 0), (0, 0)])
    dfw = features_at(rm, west, [300.0, 460.0])  # x = 700 and x = 540
    assert dfw["hereYield"].iloc[0] == pytest.approx(200.0, abs=0.01)
    assert dfw["hereYield"].iloc[1] == pytest.approx(40.0, abs=0.01)
    assert dfw["hereSignal"].iloc[1] == pytest.approx(240.0, abs=0.01)  # lights apply both ways


def test_future_headings_on_a_left_turn(tmp_path: Path) -> None:
    nodes: dict[int, tuple[float, float, Tags]] = {}
    ids = line_nodes(nodes, 1, (-200, 0), (0, 0)) + line_nodes(nodes, 100, (0, 20), (0, 200))
    rm = load(write_osm(tmp_path / "corner.osm", nodes, [(10, ids, road())]))
    edges = node_path(rm, [(-200, 0), (0, 200)])
    df = features_at(rm, edges, [160.0, 199.5, 250.0])
    assert df["here50mHeading"].iloc[0] == pytest.approx(90.0, abs=0.5)  # 10 m past the corner
    assert df["here20mHeading"].iloc[0] == pytest.approx(0.0, abs=0.5)
    assert df["here1mHeading"].iloc[1] == pytest.approx(90.0, abs=0.5)
    assert df["here1mHeading"].iloc[0] == pytest.approx(0.0, abs=0.5)
    assert df["hereCurrentHeading"].iloc[0] == pytest.approx(90.0, abs=0.5)  # east
    assert abs(wrap_deg(df["hereCurrentHeading"].iloc[2])) < 0.5  # north
    # the same corner driven the other way is a right turn: -90
    back = features_at(rm, node_path(rm, [(0, 200), (-200, 0)]), [160.0])
    assert back["here50mHeading"].iloc[0] == pytest.approx(-90.0, abs=0.5)
    assert df["hereIntersection"].isna().all()  # a bend, not a junction


def test_unmatched_rows_are_nan(four_way: RoadMap) -> None:
    edges = node_path(four_way, [(0, -200), (0, 0), (0, 200)])
    df = features_at(four_way, edges, [np.nan, 50.0])
    assert df.iloc[0].drop("hereSegmentOthersHeading").isna().all()
    assert df["hereSegmentOthersHeading"].iloc[0] == ()
    assert df.iloc[1][["hereIntersection", "hereSpeedLimit", "hereCurvature"]].notna().all()


def test_annotate_csv_end_to_end(tmp_path: Path, four_way: RoadMap) -> None:
    """The CLI contract on a trace with a broken row and rows off the map."""
    map_path = Path(four_way.source_path)
    t = np.arange(0.0, 30.0, 0.1)
    y = -190.0 + 10.0 * np.floor(t)  # 1 Hz fixes held at 10 Hz, 10 m/s north-bound
    lat, lon = np.array([to_latlon(0.3, v) for v in y]).T
    lat[150:160] = np.nan  # a GPS dropout
    lat[-20:], lon[-20:] = to_latlon(5000.0, 5000.0)  # off the map
    trace = pd.DataFrame({"time": t, "lat": lat, "lon": lon, "extra": np.arange(t.size)})
    gps_dir = tmp_path / "gps"
    gps_dir.mkdir()
    trace.to_csv(gps_dir / "a.csv", index=False)
    out = annotate_csv(map_path, gps_dir, tmp_path / "out", tmp_path / "renders")
    df = pd.read_csv(out[0])
    assert len(df) == t.size and (df["extra"] == np.arange(t.size)).all()
    for col in ("matched_lat", "matched_lon", "osm_way_id", *FEATURE_COLUMNS, "here", "tomtom"):
        assert col in df.columns
    assert df["hereIntersection"].iloc[5] == pytest.approx(190.0, abs=6.0)
    assert df["hereIntersection"].iloc[-1:].isna().all()
    assert parse_heading_list(df["hereSegmentOthersHeading"].iloc[5]) == pytest.approx(
        (-90.0, 90.0), abs=2.0
    )
    assert (tmp_path / "renders" / df["here"].iloc[0]).is_file()
    assert (tmp_path / "renders" / df["tomtom"].iloc[-1]).is_file()
    assert df["here"].iloc[3] == "a/here/img00003.png"
    leftovers = [p for p in (tmp_path / "renders").rglob("*") if p.name.startswith(".")]
    assert leftovers == []
