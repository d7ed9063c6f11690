"""The simulate stage end to end on the tiny world: layout, sensors, ground truth, determinism."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from semdrive.config import load_config, to_dict
from semdrive.recording.reader import read_recordings, route_info
from semdrive.world.plausibility import plausibility_report
from semdrive.world.probes import ProbeRun, free_flow_table, probe_run


def test_tiny_world_writes_drive360_recordings(tiny_world: Path) -> None:
    table, report = read_recordings(tiny_world / "recordings", image_check="decode")
    assert report.malformed_rows == report.missing_images == report.corrupt_images == 0
    recorded = table[~table.route.str.endswith("_recovery")]
    assert sorted(recorded.route.unique()) == ["countryside_00", "helsinki_00"]
    assert len(recorded) == 800 and recorded.chapter.nunique() == 2
    assert np.allclose(np.diff(table[table.route == "helsinki_00"].time), 0.1)
    labels = cv2.imread(str(tiny_world / "recordings" / table.cameraFrontLabel.iloc[0]), -1)
    assert labels.shape == (90, 160) and set(np.unique(labels)) <= set(range(19))
    info = route_info(tiny_world / "recordings" / "helsinki_00")
    assert (tiny_world / "recordings" / info["map_file"]).is_file()  # relative to the root
    assert len(set(info["chapters"].values())) == 2  # a driver profile per chapter
    for free_flow in (tiny_world / "maps").glob("*.freeflow.csv"):
        assert free_flow.read_text().count("\n") > 5


def test_recovery_streams_redrive_only_training_chapters_near_the_path(tiny_world: Path) -> None:
    """tiny.yaml re-drives every training chapter: chapter 0 of both routes (chapter 1 of each
    is held out); the stream keeps the recorded times, traffic light states and speeds, and
    its poses stay within about 2 m of the human's path."""
    table, _ = read_recordings(
        tiny_world / "recordings", image_check="decode", with_ground_truth=True
    )
    for route in ("helsinki_00", "countryside_00"):
        human = table[(table.route == route) & (table.chapter == 0)].reset_index(drop=True)
        stream = table[table.route == f"{route}_recovery"].reset_index(drop=True)
        assert stream.chapter.unique().tolist() == [0]  # never the held-out chapter 1
        assert len(stream) == len(human) and (stream.time == human.time).all()
        assert (stream.traffic_light_state.fillna("") == human.traffic_light_state.fillna("")).all()
        assert np.abs(stream.canSpeed - human.canSpeed).max() < 2.0  # the same pace
        north = np.radians(stream.true_latitude - human.true_latitude) * 6_371_000.0
        east = np.radians(stream.true_longitude - human.true_longitude) * 6_371_000.0
        apart = np.hypot(north, east * np.cos(np.radians(human.true_latitude)))
        assert apart.max() < 2.5 and apart.max() > 0.2  # off the path, and back
        info = route_info(tiny_world / "recordings" / f"{route}_recovery")
        assert info["recovery_of"] == route
    summary = json.loads((tiny_world / "simulate_summary.json").read_text())
    assert summary["recovery_frames"] == 400 and summary["frames"] == 800
    figures = {r["route"]: r["recovery"] for r in summary["routes"]}
    assert 0.2 < figures["helsinki_00"]["offset_m_max"] < 2.5


def test_tiny_world_is_plausible(tiny_world: Path) -> None:
    cfg = to_dict(load_config("world_report"))
    report = plausibility_report(tiny_world, cfg["human_limits"], cfg["definitions"])
    assert report["red_light_crossings"] == 0
    # the ego drives within human limits on both maps, every profile (40 s routes: no
    # turn statistics to speak of, so only the accelerations are asserted)
    assert set(report["driving"]) >= {"all", "helsinki", "countryside"}
    for scope, figures in report["driving"].items():
        assert figures["lateral_accel_mps2"]["max"] <= 5.0, scope
        assert figures["decel_p99_mps2"] <= 3.5, scope
    checks = {(c["check"], c["scope"]): c["pass"] for c in report["human_checks"]}
    assert checks[("lateral_accel_p99_mps2", "helsinki")]
    assert checks[("red_light_crossings", "all")]
    assert report["hours"] == pytest.approx(80 / 3600, rel=0.02)
    assert 2.0 < report["gps_error_m_at_fix"]["p50"] < 8.0
    for limit, speeds in report["speed_kmh_by_limit"].items():
        assert speeds["share_over_limit_10pct"] < 0.05, limit
    json.dumps(report)


def _digest(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.name != "route.json":
            digest.update(path.read_bytes())
    return digest.hexdigest()


def test_simulation_is_deterministic_for_a_seed(tmp_path: Path) -> None:
    from semdrive.world.simulate import simulate_world

    route = "[{name:countryside_00,map:countryside,duration_s:6,chapter_s:3}]"
    world = to_dict(load_config("simulate", ["world=tiny", f"world.routes={route}"]).world)
    simulate_world(world, tmp_path / "a", workers=1)
    simulate_world(world, tmp_path / "b", workers=1)
    a, b = (tmp_path / x / "recordings" / "countryside_00" for x in "ab")
    assert _digest(a) == _digest(b)


def _edge_data(path: Path, minutes: dict[tuple[float, float], float]) -> Path:
    """A SUMO edgeData file: way 77's one edge at the given speed (m/s) per interval."""
    intervals = "".join(
        f'<interval begin="{b}" end="{e}" id="probe">'
        f'<edge id="77#0" speed="{v}" occupancy="1.0" sampledSeconds="30"/></interval>'
        for (b, e), v in minutes.items()
    )
    path.write_text(f"<meandata>{intervals}</meandata>")
    return path


def test_no_held_out_chapter_feeds_the_free_flow_speeds(tmp_path: Path) -> None:
    splits = {"val": ["r_val"], "test": ["r_train:1"]}
    # r_train's chapter 1 (SUMO 80-140 s: 20 s warm-up, 60 s chapters) drove at 30 m/s,
    # the rest of its run at 10 m/s; the held-out route r_val drove at 20 m/s throughout
    own = _edge_data(tmp_path / "train.xml", {(20, 80): 10.0, (80, 140): 30.0, (140, 200): 10.0})
    held = _edge_data(tmp_path / "val.xml", {(20, 80): 20.0})
    run = probe_run(own, "r_train", 3, 60.0, 20.0, splits)
    assert run is not None and run.excluded_s == ((80.0, 140.0),)
    assert probe_run(held, "r_val", 1, 60.0, 20.0, splits) is None
    table = free_flow_table([run])
    assert table.free_flow_kmh.tolist() == [36.0]  # 10 m/s only
    assert table.sampled_s.tolist() == [60.0]
    # without the splits every minute counts
    assert free_flow_table([ProbeRun(own)]).free_flow_kmh.iloc[0] == pytest.approx(60.0)
