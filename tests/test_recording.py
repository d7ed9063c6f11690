"""Reader and writer of Drive360-layout recordings, on small files the tests write."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from semdrive.recording.reader import (
    parse_heading_list,
    read_drive360_csv,
    read_embedded_route,
    read_recordings,
)
from semdrive.recording.schema import EMBEDDED_RECORDING_COLUMNS, GROUND_TRUTH_COLUMNS
from semdrive.recording.writer import RouteWriter

HEADER = (
    "cameraRight,cameraFront,cameraRear,cameraLeft,here,tomtom,gpsLatitude,gpsLongitude,"
    "gpsAltitude,gpsPrecision,hereSpeedLimit,hereSignal,hereSegmentOthersHeading,"
    "canSteering,canSpeed,chapter"
)


def _image(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((9, 16, 3), 128, np.uint8))


def _drive360(tmp_path: Path, rows: int = 25) -> Path:
    """A Drive360-style CSV of one chapter; CAN in the file is 1 s (10 rows) ahead."""
    lines = [HEADER]
    for i in range(rows):
        cam = f"route1/cameraFront/image/3/img{i:05d}.jpg"
        _image(tmp_path / cam)
        steer = float(i)  # the file's row i holds the steering of frame i + 10
        lines.append(
            f',{cam},,,,,47.37{i:02d},8.54,400,3.0,50,{120 - i},"[10.0, -95.5]",'
            f"{steer},{10.0 + i},3"
        )
    csv_path = tmp_path / "drive360challenge_test.csv"
    csv_path.write_text("\n".join(lines) + "\n")
    return csv_path


def test_drive360_undoes_the_one_second_shift(tmp_path: Path) -> None:
    frame, report = read_drive360_csv(_drive360(tmp_path))
    assert report.malformed_rows == 0 and report.missing_images == 0
    assert len(frame) == 25
    # frame 10's true steering is what the file put on row 0
    assert frame.loc[frame.frame == 10, "canSteering"].item() == 0.0
    assert frame.loc[frame.frame == 24, "canSpeed"].item() == 10.0 + 14
    assert frame.canSteering.iloc[:10].isna().all()
    assert report.rows_without_can == 10
    assert frame.route.unique().tolist() == ["route1"]
    assert frame.time.iloc[-1] == pytest.approx(2.4)
    assert frame.hereSegmentOthersHeading.iloc[0] == (10.0, -95.5)


def test_drive360_speed_unit_and_no_shift(tmp_path: Path) -> None:
    frame, _ = read_drive360_csv(_drive360(tmp_path), can_shift_rows=0, speed_unit="mps")
    assert frame.canSpeed.iloc[0] == pytest.approx(36.0)
    assert frame.canSteering.iloc[0] == 0.0
    with pytest.raises(ValueError, match="speed_unit"):
        read_drive360_csv(_drive360(tmp_path), speed_unit="mph")  # type: ignore[arg-type]


def test_drive360_counts_malformed_rows_and_missing_images(tmp_path: Path) -> None:
    csv_path = _drive360(tmp_path, rows=12)
    (tmp_path / "route1/cameraFront/image/3/img00004.jpg").unlink()
    (tmp_path / "route1/cameraFront/image/3/img00005.jpg").write_bytes(b"not a jpeg")
    with csv_path.open("a") as handle:
        handle.write("too,few,fields\n")
        handle.write(",route1/cameraFront/image/3/img00099.jpg,,,,,47.3,8.5,400,3,50,1,,abc,5,3\n")
        handle.write(",route1/cameraFront/image/3/img00098.jpg,,,,,47.3,8.5,400,3,50,1,,1,5,\n")
        handle.write(",no-image-path,,,,,47.3,8.5,400,3,50,1,,1,5,3\n")
        handle.write(",route1/cameraFront/image/3/img00097.jpg,,,,,nan,,400,3,,,,1,5,3\n")
    frame, report = read_drive360_csv(csv_path, image_check="decode")
    assert report.rows_in_file == 17
    assert report.malformed_rows == 4  # field count, bad steering, no chapter, no path
    assert report.rows_kept == 13 == len(frame)
    assert report.missing_images == 2  # img00004 and the never-written img00097
    assert report.corrupt_images == 1
    assert report.rows_without_gps == 1
    assert (~frame.image_ok).sum() == 3
    assert report.examples  # the report says what it met
    assert "malformed" in report.summary()


def test_drive360_rejects_a_file_that_is_not_drive360(tmp_path: Path) -> None:
    path = tmp_path / "other.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="missing columns"):
        read_drive360_csv(path)
    path.write_text("")
    with pytest.raises(ValueError, match="no data rows"):
        read_drive360_csv(path)


@pytest.mark.parametrize(
    ("cell", "expected"),
    [("[10.0, -95.5]", (10.0, -95.5)), ("12;-3", (12.0, -3.0)), ("", ()), (float("nan"), ())],
)
def test_heading_list_cells(cell: object, expected: tuple[float, ...]) -> None:
    assert parse_heading_list(cell) == expected


def _embedded_route(root: Path, route: str, frames: int = 6) -> None:
    rng = np.random.default_rng(0)
    rec, truth = [], []
    with RouteWriter(root, route) as writer:
        for i in range(frames):
            chapter = i // 3
            rgb = rng.integers(0, 255, (9, 16, 3), dtype=np.uint8)
            labels = np.full((9, 16), 13, np.uint8)
            cam, lab = writer.write_frame(chapter, i % 3, rgb, labels)
            base = {"time": i / 10, "chapter": chapter, "frame": i % 3}
            rec.append(base | {"cameraFront": cam, "cameraFrontLabel": lab, "gpsLatitude": 60.1,
                               "gpsLongitude": 24.9, "gpsPrecision": 3.6, "canSteering": -2.0,
                               "canSpeed": 30.0})  # fmt: skip
            truth.append(base | {c: 0 for c in GROUND_TRUTH_COLUMNS if c not in base})
        writer.write_tables(pd.DataFrame(rec), pd.DataFrame(truth), {"route": route})


def test_embedded_round_trip(tmp_path: Path) -> None:
    _embedded_route(tmp_path, "city_00")
    _embedded_route(tmp_path, "country_00")
    frame, report = read_embedded_route(tmp_path / "city_00", image_check="decode")
    assert report.malformed_rows == report.missing_images == 0
    assert list(frame.columns[: len(EMBEDDED_RECORDING_COLUMNS) + 1]) == [
        "route",
        *EMBEDDED_RECORDING_COLUMNS,
    ]
    label = cv2.imread(str(tmp_path / frame.cameraFrontLabel.iloc[0]), cv2.IMREAD_UNCHANGED)
    assert label.shape == (9, 16) and (label == 13).all()
    both, total = read_recordings(tmp_path, with_ground_truth=True)
    assert sorted(both.route.unique()) == ["city_00", "country_00"]
    assert total.rows_kept == 12 and "speed_limit_kmh" in both


def test_a_failed_route_leaves_nothing_behind(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), RouteWriter(tmp_path, "broken") as writer:
        writer.write_frame(0, 0, np.zeros((9, 16, 3), np.uint8), np.zeros((9, 16), np.uint8))
        raise RuntimeError("simulator died")
    assert list(tmp_path.iterdir()) == []
