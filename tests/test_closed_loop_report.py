"""The report's closed-loop part on drive folders made here: a human reference and model
drivers on one straight chapter, with metrics.json consistent with their steps and events."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr

from semdrive.driving.pictures import DriveVideo, count_frames, plot_chapter
from semdrive.evaluation.closed_loop_report import (
    TABLE_COLUMNS,
    closed_loop_table,
    floors_text,
    open_vs_closed,
    read_drives,
    write_closed_loop,
)

ROUTE_M = 100.0
#: (driver, kind, completion %, autonomy %, driving score, events by kind)
DRIVERS = [
    ("semantic", "model", 80.0, 70.0, 40.0, {"lane_departure": 3, "intervention": 1}),
    ("human", "reference", 100.0, 100.0, 100.0, {}),
    ("camera", "model", 60.0, 50.0, 20.0, {"lane_departure": 2, "collision_vehicle": 1}),
    ("full", "model", 95.0, 90.0, 85.0, {"red_light": 1}),
]
ORDER = ["camera", "semantic", "full"]
#: Table II's rows of the three models (and one without a drive)
OPEN_LOOP = pd.DataFrame(
    {"Model": ["camera", "semantic", "full", "render"], "S A_δ ↓": [900.0, 400.0, 300.0, 50.0],
     "S A_v ↓": [60.0, 30.0, 45.0, 10.0]}
)  # fmt: skip


def _steps(completion_pct: float) -> pd.DataFrame:
    """A straight 100 m chapter driven to ``completion_pct`` at 10 m/s, 0.1 s steps."""
    time_s = np.arange(0.0, completion_pct / 10.0 + 1e-9, 0.1)
    progress_m = 10.0 * time_s
    n = len(time_s)
    return pd.DataFrame(
        {"route": "r0", "chapter": 1, "time_s": time_s, "x_m": progress_m, "y_m": 0.2 * time_s,
         "heading_rad": 0.0, "speed_mps": 10.0, "accel_mps2": 0.0, "steering_wheel_deg": 0.0,
         "curvature_1pm": 0.0, "predicted_steering_deg": 0.0, "predicted_speed_kmh": 36.0,
         "human_x_m": progress_m, "human_y_m": 0.0, "human_steering_deg": 0.0,
         "human_speed_kmh": 36.0, "route_progress_m": progress_m, "route_length_m": ROUTE_M,
         "lane_offset_m": 0.0, "speed_limit_kmh": 50.0, "off_road": np.zeros(n, bool)}
    )  # fmt: skip


def _events(kinds: dict[str, int]) -> pd.DataFrame:
    rows = [
        {"route": "r0", "chapter": 1, "time_s": 1.0 + k, "x_m": 10.0 + 10 * k, "y_m": 0.5,
         "kind": kind, "detail": ""}
        for kind, n in kinds.items() for k in range(n)
    ]  # fmt: skip
    columns = ["route", "chapter", "time_s", "x_m", "y_m", "kind", "detail"]
    return pd.DataFrame(rows, columns=columns)


def _metrics(driver: str, kind: str, completion: float, autonomy: float, score: float,
             events: dict[str, int]) -> dict:  # fmt: skip
    distance_m = ROUTE_M * completion / 100
    metrics = {
        "route_completion_pct": completion, "elapsed_s": distance_m / 10.0,
        "distance_m": distance_m, "collisions_vehicle": events.get("collision_vehicle", 0),
        "collisions_pedestrian": events.get("collision_pedestrian", 0),
        "red_lights": events.get("red_light", 0),
        "lane_departures": events.get("lane_departure", 0),
        "off_road_s": 0.0, "speeding_pct": 0.0, "jerk_p95_mps3": 0.5,
        "lateral_accel_p95_mps2": 0.1, "mean_speed_kmh": 36.0, "human_mean_speed_kmh": 36.0,
        "speed_ratio": 1.0, "interventions": events.get("intervention", 0),
        "autonomy_pct": autonomy, "driving_score": score,
        "infractions_per_km": sum(events.values()) / max(distance_m / 1000, 1e-3),
    }  # fmt: skip
    model = kind == "model"
    return {
        "driver": driver, "kind": kind, "experiment": driver if model else None,
        "seed": 0 if model else None, "chapters": {"r0:1": metrics}, "total": metrics,
    }  # fmt: skip


def make_drives(drive_dir: Path, drivers: list = DRIVERS) -> Path:
    for driver, kind, completion, autonomy, score, events in drivers:
        folder = drive_dir / driver
        folder.mkdir(parents=True)
        _steps(completion).to_parquet(folder / "steps.parquet")
        _events(events).to_parquet(folder / "events.parquet")
        metrics = _metrics(driver, kind, completion, autonomy, score, events)
        (folder / "metrics.json").write_text(json.dumps(metrics))
    (drive_dir / "still_running").mkdir()  # no metrics.json: skipped
    return drive_dir


def test_table_puts_references_first_then_models_in_the_report_order(tmp_path: Path) -> None:
    drives = read_drives(make_drives(tmp_path / "drive"))
    assert sorted(drives.driver) == ["camera", "full", "human", "semantic"]
    table = closed_loop_table(drives, ORDER)
    assert list(table.columns) == ["Driver", *(header for header, _ in TABLE_COLUMNS)]
    assert list(table.Driver) == ["human", "camera", "semantic", "full"]
    assert table.set_index("Driver").loc["semantic", "Lane departures"] == 3
    unknown_last = closed_loop_table(drives, ["full"])
    assert list(unknown_last.Driver) == ["human", "full", "camera", "semantic"]


def test_open_loop_errors_are_rank_correlated_with_closed_loop_scores(tmp_path: Path) -> None:
    drives = read_drives(make_drives(tmp_path / "drive"))
    result = open_vs_closed(OPEN_LOOP, drives)
    assert result["n_models"] == 3 and sorted(result["models"]) == sorted(ORDER)
    for open_name, column in (("A_delta", "S A_δ ↓"), ("A_v", "S A_v ↓")):
        errors = OPEN_LOOP.set_index("Model").loc[ORDER, column]
        for closed in ("autonomy_pct", "driving_score"):
            scores = drives.set_index("driver").loc[ORDER, closed]
            expected = spearmanr(errors, scores)
            pair = result["pairs"][f"{open_name}~{closed}"]
            assert pair["rho"] == pytest.approx(expected.statistic)
            assert pair["p"] == pytest.approx(expected.pvalue)
    perfect = result["pairs"]["A_delta~autonomy_pct"]
    # 3 models in perfect reverse order: 2 of the 6 orderings are as extreme (two-sided)
    assert perfect["rho"] == pytest.approx(-1.0) and perfect["p_exact"] == pytest.approx(1 / 3)


def test_fewer_than_three_models_give_no_correlation(tmp_path: Path) -> None:
    drives = read_drives(make_drives(tmp_path / "drive", DRIVERS[:3]))
    result = open_vs_closed(OPEN_LOOP, drives)
    assert result["n_models"] == 2
    for pair in result["pairs"].values():
        assert pair["rho"] is None and pair["p"] is None and "fewer than 3" in pair["reason"]
    constant = OPEN_LOOP.assign(**{"S A_v ↓": 5.0})
    pair = open_vs_closed(constant, read_drives(tmp_path / "drive"))["pairs"]["A_v~driving_score"]
    assert pair["rho"] is None


def test_report_files_name_the_most_common_failure(tmp_path: Path) -> None:
    drive_dir = make_drives(tmp_path / "drive")
    with DriveVideo(drive_dir / "semantic" / "drive.mp4", max_frames=500) as video:
        for k in range(3):
            video.add(np.zeros((40, 60, 3), np.uint8), None, 0.1 * k, None, None, (0.0, 30.0))
    reports = tmp_path / "reports"
    written = write_closed_loop(drive_dir, reports, ORDER, OPEN_LOOP)
    assert {p.name for p in written} == {
        "closed_loop.csv", "closed_loop.md", "closed_loop_chapter.png"
    }  # fmt: skip
    assert all(p.is_file() and p.stat().st_size > 0 for p in written)
    assert list(pd.read_csv(reports / "closed_loop.csv").Driver) == ["human", *ORDER]
    markdown = (reports / "closed_loop.md").read_text()
    # lane departures: 3 (semantic) + 2 (camera), more than any other kind
    assert "Most common failure across the 3 model drivers: `lane_departure` (5 events" in markdown
    assert "rho = -1.000" in markdown and "n = 3" in markdown
    # the video stays in its drive's (DVC-tracked) folder: the report links it, git holds none
    assert "[../drive/semantic/drive.mp4](../drive/semantic/drive.mp4)" in markdown
    assert count_frames(drive_dir / "semantic" / "drive.mp4") == 3
    assert not (reports / "drive.mp4").exists()


def test_no_drive_folder_writes_nothing(tmp_path: Path) -> None:
    reports = tmp_path / "reports"
    assert write_closed_loop(tmp_path / "drive", reports, ORDER, OPEN_LOOP) == []
    assert not reports.exists()


def test_chapter_plot_and_video_are_written_and_read_back(tmp_path: Path) -> None:
    steps, events = _steps(80.0), _events({"intervention": 1, "red_light": 2})
    out = plot_chapter(steps, events, tmp_path / "chapter.png", "semantic r0:1")
    assert out.is_file() and out.read_bytes()[:4] == b"\x89PNG"
    rng = np.random.default_rng(0)
    with DriveVideo(tmp_path / "drive.mp4", max_frames=20) as video:
        for k in range(25):  # the last 5 are past max_frames
            camera = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            render = rng.integers(0, 255, (100, 100, 3), dtype=np.uint8) if k % 2 else None
            video.add(camera, render, 0.1 * k, (10.0, 30.0), (12.0, float("nan")), (11.0, 31.0))
    assert video.frames == 20 and video.path == tmp_path / "drive.mp4"
    assert count_frames(video.path) == 20
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp left
    with pytest.raises(RuntimeError), DriveVideo(tmp_path / "broken.mp4") as video:
        video.add(np.zeros((8, 8, 3), np.uint8), None, 0.0, None, None, (0.0, 0.0))
        raise RuntimeError("drive failed")
    assert list(tmp_path.glob("*broken*")) == []


def test_floors_come_after_the_references_and_every_model_is_checked_against_them(
    tmp_path: Path,
) -> None:
    floors = [
        ("stand_still", "trivial", 0.0, 0.0, 0.0, {"intervention": 2}),
        ("constant", "trivial", 30.0, 55.0, 10.0, {"intervention": 1}),
    ]
    drives = read_drives(make_drives(tmp_path / "drive", [*DRIVERS, *floors]))
    table = closed_loop_table(drives, ORDER)
    assert list(table.Driver) == ["human", "stand_still", "constant", "camera", "semantic",
                                  "full"]  # fmt: skip
    text = floors_text(drives)
    # camera's autonomy (50 %) is below the constant driver's 55 %: named, with the metric
    assert "1 of the 3 models do not score above them: camera (autonomy_pct)" in text
    assert "every one" in floors_text(drives[drives.driver != "constant"])


def test_the_table_gives_the_spread_over_chapters(tmp_path: Path) -> None:
    folder = make_drives(tmp_path / "drive", DRIVERS[:1]) / "semantic"
    metrics = json.loads((folder / "metrics.json").read_text())
    chapters = {f"r0:{k}": {**metrics["total"], "autonomy_pct": a}
                for k, a in enumerate((60.0, 70.0, 80.0))}  # fmt: skip
    (folder / "metrics.json").write_text(json.dumps({**metrics, "chapters": chapters}))
    row = read_drives(tmp_path / "drive").iloc[0]
    # mean 70, sd 10 over 3 chapters: t(0.975, 2) * 10 / sqrt(3)
    assert row["autonomy_pct_ci"] == pytest.approx(4.302653 * 10.0 / np.sqrt(3.0), rel=1e-5)
    assert row["route_completion_pct_ci"] == 0.0  # the same completion on every chapter
