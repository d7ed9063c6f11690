"""Front camera: scene building from a tiny hand-written OSM map and the renderer.

The map is a signalised crossroads (2 x 300 m, one lane each way, 50 km/h so that
netconvert guesses sidewalks and crosswalks), a side road with a give-way node, a
footway crossing, a 12 m building and a park. It is converted with SUMO's netconvert
in a temporary folder, so the test data is made here and nothing is downloaded.
"""

from __future__ import annotations

import math
import pickle
import subprocess
from pathlib import Path

import numpy as np
import pytest

from semdrive.sensors import labels as L
from semdrive.sensors.camera import CameraRenderer, _clip_polygons, sample_photometric
from semdrive.sensors.scene import StaticScene
from semdrive.world.state import AgentState

LAT0, LON0 = 60.17, 24.94


def _lat_lon(x_m: float, y_m: float) -> tuple[float, float]:
    return LAT0 + y_m / 111320.0, LON0 + x_m / (111320.0 * math.cos(math.radians(LAT0)))


def _write_osm(path: Path) -> None:
    nodes = {
        1: (0, 0, {"highway": "traffic_signals"}),
        2: (-150, 0, {}),
        3: (150, 0, {}),
        4: (0, -150, {}),
        5: (0, 150, {}),
        6: (40, 0, {"highway": "crossing", "crossing": "zebra"}),
        7: (40, -30, {}),
        8: (40, 30, {}),
        9: (0, 100, {}),
        10: (-120, 100, {}),
        11: (-12, 100, {"highway": "give_way"}),
        20: (25, -20, {}),
        21: (55, -20, {}),
        22: (55, -45, {}),
        23: (25, -45, {}),
        30: (-100, 20, {}),
        31: (-30, 20, {}),
        32: (-30, 80, {}),
        33: (-100, 80, {}),
    }
    main = {"highway": "secondary", "lanes": "2", "maxspeed": "50"}
    ways = {
        100: ([2, 1, 6, 3], main),
        101: ([4, 1, 9, 5], main),
        102: ([7, 6, 8], {"highway": "footway", "footway": "crossing"}),
        103: ([10, 11, 9], {"highway": "residential"}),
        104: ([20, 21, 22, 23, 20], {"building": "yes", "height": "12"}),
        105: ([30, 31, 32, 33, 30], {"leisure": "park"}),
    }
    out = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">']
    for nid, (x, y, tags) in nodes.items():
        lat, lon = _lat_lon(x, y)
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        out.append(f'<node id="{nid}" version="1" lat="{lat:.8f}" lon="{lon:.8f}">{t}</node>')
    for wid, (refs, tags) in ways.items():
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        out.append(f'<way id="{wid}" version="1">{nd}{t}</way>')
    out.append("</osm>")
    path.write_text("\n".join(out), encoding="utf-8")


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    sumo = pytest.importorskip("sumo")
    sumolib = pytest.importorskip("sumolib")
    tmp = tmp_path_factory.mktemp("camera")
    osm = tmp / "tiny.osm"
    net = tmp / "tiny.net.xml"
    _write_osm(osm)
    netconvert = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
    subprocess.run(
        [
            str(netconvert),
            "--osm-files",
            str(osm),
            "-o",
            str(net),
            "--sidewalks.guess",
            "true",
            "--crossings.guess",
            "true",
            "--no-warnings",
            "true",
        ],
        check=True,
        capture_output=True,
    )
    scene = StaticScene.from_files(net, osm, seed=0)
    sumo_net = sumolib.net.readNet(str(net))
    # the eastbound car lane of the west arm, ending at the signalised junction
    lane = next(ln for ln in sumo_net.getEdge("100#0").getLanes() if ln.allows("passenger"))
    shape = np.asarray(lane.getShape())[:, :2]
    end = shape[-1]
    d = (shape[-1] - shape[-2]) / np.linalg.norm(shape[-1] - shape[-2])
    return {
        "scene": scene,
        "net": sumo_net,
        "end": end,
        "dir": d,
        "start": shape[0],
        "tl": scene.head_tl[0],
    }


def _pose(world: dict, metres_before_end: float) -> tuple[float, float, float]:
    p = world["end"] - world["dir"] * metres_before_end
    return float(p[0]), float(p[1]), math.atan2(world["dir"][1], world["dir"][0])


def _car_ahead(pose: tuple[float, float, float], ahead_m: float) -> AgentState:
    x, y, h = pose
    return AgentState(
        "car", x + ahead_m * math.cos(h), y + ahead_m * math.sin(h), h, 4.5, 1.8, 1.5, (200, 30, 30)
    )


def test_scene_contents(world: dict) -> None:
    scene: StaticScene = world["scene"]
    st = scene.stats
    assert st["buildings"] == 1
    assert st["yield_signs"] == 1
    assert st["signal_heads"] >= 4
    assert all(tl == "1" for tl, _ in scene.signal_head_keys())
    layers = set(scene.ground.ring_layer.tolist())
    assert layers == {0, 1, 2, 3, 4}  # paved, green, sidewalk, road, markings
    labels = set(scene.mat_label.tolist())
    for lab in (L.BUILDING, L.POLE, L.TRAFFIC_LIGHT, L.TRAFFIC_SIGN, L.VEGETATION):
        assert lab in labels


def test_shapes_dtypes_and_every_pixel_labelled(world: dict) -> None:
    for w, h in ((160, 90), (320, 180)):
        cam = CameraRenderer(world["scene"], width=w, height=h)
        rgb, lab = cam.render(*_pose(world, 30), [], {})
        assert rgb.shape == (h, w, 3) and rgb.dtype == np.uint8
        assert lab.shape == (h, w) and lab.dtype == np.uint8
        assert lab.max() < L.NUM_CLASSES


def test_sky_on_top_road_at_bottom_centre(world: dict) -> None:
    cam = CameraRenderer(world["scene"])
    rgb, lab = cam.render(*_pose(world, 60), [], {})
    assert np.mean(lab[0] == L.SKY) > 0.9
    assert np.all(lab[: int(cam.horizon_row) - 8, 40:120] != L.ROAD)
    assert lab[-1, 80] == L.ROAD and lab[-5, 78:83].tolist() == [L.ROAD] * 5
    sky = rgb[lab == L.SKY]
    assert sky[:, 2].mean() > sky[:, 0].mean()  # blue sky


def test_car_ahead_in_centre_and_grows_when_closer(world: dict) -> None:
    cam = CameraRenderer(world["scene"])
    pose = _pose(world, 40)
    _, lab_far = cam.render(*pose, [_car_ahead(pose, 15.0)], {})
    _, lab_near = cam.render(*pose, [_car_ahead(pose, 7.0)], {})
    _, lab_none = cam.render(*pose, [], {})
    assert not np.any(lab_none == L.CAR)
    centre = lab_far[30:70, 64:96]
    assert np.count_nonzero(centre == L.CAR) > 20
    assert np.count_nonzero(lab_near == L.CAR) > 2 * np.count_nonzero(lab_far == L.CAR)


def test_ego_agent_is_not_drawn(world: dict) -> None:
    cam = CameraRenderer(world["scene"])
    pose = _pose(world, 40)
    ego = _car_ahead(pose, 0.5)  # the footprint contains the camera
    _, lab = cam.render(*pose, [ego], {})
    assert not np.any(lab == L.CAR)


def test_person_and_other_kinds_have_their_labels(world: dict) -> None:
    cam = CameraRenderer(world["scene"], width=320, height=180)
    x, y, h = _pose(world, 40)
    fx, fy = math.cos(h), math.sin(h)
    rx, ry = math.sin(h), -math.cos(h)
    agents = [
        AgentState("person", x + 9 * fx + 2 * rx, y + 9 * fy + 2 * ry, h, 0.3, 0.5, 1.75),
        AgentState("bicycle", x + 12 * fx - 2 * rx, y + 12 * fy - 2 * ry, h, 1.7, 0.65, 1.75),
        AgentState("truck", x + 30 * fx, y + 30 * fy, h, 9.0, 2.5, 3.4),
    ]
    _, lab = cam.render(x, y, h, agents, {})
    for cls in (L.PERSON, L.RIDER, L.BICYCLE, L.TRUCK):
        assert np.count_nonzero(lab == cls) > 3, L.CITYSCAPES_CLASSES[cls]


def test_signal_state_sets_the_lit_lamp(world: dict) -> None:
    cam = CameraRenderer(world["scene"], width=160, height=90)
    pose = _pose(world, 14)
    tl = world["tl"]
    rgb_r, lab_r = cam.render(*pose, [], {tl: "r" * 20})
    rgb_g, lab_g = cam.render(*pose, [], {tl: "G" * 20})
    assert np.array_equal(lab_r, lab_g)
    lamps = lab_r == L.TRAFFIC_LIGHT
    assert lamps.sum() > 4
    r, g = rgb_r[lamps].astype(int), rgb_g[lamps].astype(int)
    assert np.any((r[:, 0] > 200) & (r[:, 1] < 100))  # a lit red lamp
    assert not np.any((r[:, 1] > 200) & (r[:, 0] < 150))
    assert np.any((g[:, 1] > 200) & (g[:, 0] < 150))  # a lit green lamp
    assert not np.any((g[:, 0] > 200) & (g[:, 1] < 100))


def test_geometry_behind_the_camera_is_clipped(world: dict) -> None:
    cam = CameraRenderer(world["scene"])
    # at the dead end of the west arm, facing away from the network: the only road lies
    # behind the camera and must not show up (mirrored) anywhere, above all not in the sky
    start = world["start"] + world["dir"] * 2.0
    heading = math.atan2(-world["dir"][1], -world["dir"][0])
    _, lab = cam.render(float(start[0]), float(start[1]), heading, [], {})
    assert not np.any(lab[: math.ceil(cam.horizon_row)] != L.SKY)
    assert not np.any(lab == L.ROAD)
    # standing on the junction: the road polygon under the camera is cut, not dropped
    x, y, h = _pose(world, -6.0)
    _, lab = cam.render(x, y, h, [], {})
    assert np.all(np.isin(lab[-3:], [L.ROAD, L.SIDEWALK]))


def test_clip_polygons_against_near_plane() -> None:
    # a square in the camera's x-z plane reaching 1 m behind the camera
    sq = np.array([[-1.0, 0.5, -1.0], [1.0, 0.5, -1.0], [1.0, 0.5, 3.0], [-1.0, 0.5, 3.0]])
    out, start = _clip_polygons(sq, np.array([0, 4]), [(0.0, 0.0, 1.0, -0.1)])
    assert start.tolist() == [0, 4]
    assert np.all(out[:, 2] >= 0.1 - 1e-12)
    assert np.isclose(out[:, 2].min(), 0.1) and np.isclose(out[:, 2].max(), 3.0)
    # a ring entirely behind is emptied, one entirely in front is untouched
    shift = np.array([0.0, 0.0, 5.0])
    both = np.concatenate([sq - shift, sq + shift])
    out, start = _clip_polygons(both, np.array([0, 4, 8]), [(0.0, 0.0, 1.0, -0.1)])
    assert start.tolist() == [0, 0, 4] and np.allclose(out, sq + shift)


def test_deterministic_and_photometric_changes_rgb_only(world: dict) -> None:
    scene = world["scene"]
    cam = CameraRenderer(scene)
    pose = _pose(world, 25)
    agents = [_car_ahead(pose, 12.0)]
    states = {world["tl"]: "G" * 20}
    a = cam.render(*pose, agents, states)
    b = CameraRenderer(scene).render(*pose, agents, states)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    photo = sample_photometric(np.random.default_rng(3), 0.3)
    p1 = cam.render(*pose, agents, states, photometric=photo, rng=np.random.default_rng(7))
    p2 = cam.render(*pose, agents, states, photometric=photo, rng=np.random.default_rng(7))
    p3 = cam.render(*pose, agents, states, photometric=photo, rng=np.random.default_rng(8))
    assert np.array_equal(p1[0], p2[0])
    assert not np.array_equal(p1[0], p3[0])
    assert not np.array_equal(p1[0], a[0])
    assert np.array_equal(p1[1], a[1])
    dark = cam.render(*pose, agents, states, photometric={"brightness": 0.5})[0]
    assert dark.mean() < 0.6 * a[0].mean()
    warm = cam.render(*pose, agents, states, photometric={"colour_r": 1.2, "color_b": 0.8})[0]
    assert warm[..., 0].mean() > a[0][..., 0].mean() > 0
    assert warm[..., 2].mean() < a[0][..., 2].mean()
    with pytest.raises(ValueError):
        cam.render(*pose, agents, states, photometric={"brightnes": 0.5})


def test_scene_pickles_and_renders_the_same(world: dict) -> None:
    scene = world["scene"]
    clone = pickle.loads(pickle.dumps(scene))
    pose = _pose(world, 20)
    a = CameraRenderer(scene).render(*pose, [], {})
    b = CameraRenderer(clone).render(*pose, [], {})
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_labels_module() -> None:
    assert len(L.CITYSCAPES_CLASSES) == L.NUM_CLASSES == len(L.CITYSCAPES_PALETTE) == 19
    assert L.CITYSCAPES_CLASSES[L.TRAFFIC_LIGHT] == "traffic light"
    assert L.SKY == 10 and L.BICYCLE == 18 and L.VOID == 255
    lab = np.array([[L.ROAD, L.SKY], [L.VOID, L.CAR]], np.uint8)
    col = L.colorize(lab)
    assert col.shape == (2, 2, 3)
    assert tuple(col[0, 0]) == (128, 64, 128) and tuple(col[1, 0]) == L.VOID_COLOUR
