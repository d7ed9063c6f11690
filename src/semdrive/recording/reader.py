"""Reads real Drive360 CSVs and embedded recordings into one typed table.

The table has one row per 10 Hz frame with the columns ``route``, ``chapter``,
``frame``, ``time`` (s since the chapter start for Drive360, since the route
start for embedded recordings), ``cameraFront`` (path relative to the data
root), the GPS columns, ``canSteering`` (deg, + = left), ``canSpeed`` (km/h),
whatever ``here*`` columns the file has (floats; ``hereSegmentOthersHeading``
as a tuple of floats) and ``image_ok``.

Bad input never crashes the reader and is never dropped silently: rows that
cannot be parsed are dropped and counted, rows whose camera image is missing
or corrupt are kept with ``image_ok = False`` and counted, and the counts come
back in a :class:`ReadReport` (also logged).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pandas as pd

from semdrive.recording.schema import (
    CAMERA_FRONT,
    CAN_COLUMNS,
    GPS_COLUMNS,
    GROUND_TRUTH_FILE,
    HERE_COLUMNS,
    LIST_COLUMNS,
    RECORDING_FILE,
    ROUTE_INFO_FILE,
)

log = logging.getLogger(__name__)

ImageCheck = Literal["none", "exists", "decode"]
SpeedUnit = Literal["kmh", "mps"]
FRAME_RATE_HZ = 10.0
_FRAME_NUMBER = re.compile(r"img(\d+)\.\w+$")
_MAX_EXAMPLES = 5


@dataclass
class ReadReport:
    """What the reader met: counts of everything it skipped or flagged."""

    source: str
    rows_in_file: int = 0
    rows_kept: int = 0
    malformed_rows: int = 0  # dropped: wrong field count, unparseable numbers, no camera path
    missing_images: int = 0  # kept, image_ok = False
    corrupt_images: int = 0  # kept, image_ok = False
    rows_without_can: int = 0  # kept, CAN is NaN (e.g. the first second after undoing the shift)
    rows_without_gps: int = 0  # kept, GPS is NaN
    examples: list[str] = field(default_factory=list)

    def note(self, message: str) -> None:
        if len(self.examples) < _MAX_EXAMPLES:
            self.examples.append(message)

    def __add__(self, other: ReadReport) -> ReadReport:
        out = ReadReport(source=f"{self.source}+{other.source}")
        for name in (
            "rows_in_file", "rows_kept", "malformed_rows", "missing_images",
            "corrupt_images", "rows_without_can", "rows_without_gps",
        ):  # fmt: skip
            setattr(out, name, getattr(self, name) + getattr(other, name))
        out.examples = (self.examples + other.examples)[:_MAX_EXAMPLES]
        return out

    def summary(self) -> str:
        return (
            f"{self.source}: {self.rows_kept}/{self.rows_in_file} rows kept, "
            f"{self.malformed_rows} malformed (dropped), {self.missing_images} missing and "
            f"{self.corrupt_images} corrupt images (flagged), {self.rows_without_can} rows "
            f"without CAN, {self.rows_without_gps} without GPS"
        )


def parse_heading_list(value: object) -> tuple[float, ...]:
    """``hereSegmentOthersHeading`` cells: "[12.0, -90.5]", "12.0;-90.5", "" or NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ()
    text = str(value).strip().strip("[]()")
    parts = [p for p in re.split(r"[;,\s]+", text) if p]
    return tuple(float(p) for p in parts)


def _read_rows(path: Path, report: ReadReport) -> pd.DataFrame:
    """CSV rows as strings; rows with the wrong number of fields are counted and dropped."""
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            return pd.DataFrame()
        rows = []
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            report.rows_in_file += 1
            if len(row) != len(header):
                report.malformed_rows += 1
                report.note(f"line {line_no}: {len(row)} fields, expected {len(header)}")
                continue
            rows.append(row)
    return pd.DataFrame(rows, columns=header, dtype="string")


def _to_float(frame: pd.DataFrame, column: str, report: ReadReport, *, required: bool) -> None:
    """Parse a numeric column; a non-empty cell that is not a number makes the row malformed."""
    raw = frame[column].str.strip()
    values = pd.to_numeric(raw, errors="coerce")
    bad = values.isna() & raw.fillna("").ne("") & ~raw.str.lower().isin(["nan", "none"])
    if required:
        bad |= values.isna() & raw.fillna("").eq("")
    if bad.any():
        frame.loc[bad, "_malformed"] = True
        first = bad.idxmax()
        report.note(f"row {first}: {column}={frame.at[first, column]!r} is not a number")
    frame[column] = values.astype(float)


def _parse_typed(
    frame: pd.DataFrame, required: tuple[str, ...], report: ReadReport
) -> pd.DataFrame:
    """Parse the numeric and list columns both readers share; drop (and count) malformed rows."""
    for column in required:
        _to_float(frame, column, report, required=True)
    numeric = (*CAN_COLUMNS, *GPS_COLUMNS, "gpsAltitude", *HERE_COLUMNS)
    for column in numeric:
        if column in frame and column not in LIST_COLUMNS:
            _to_float(frame, column, report, required=False)
    frame = _drop_malformed(frame, report)
    for column in LIST_COLUMNS:
        if column in frame:
            frame[column] = _parse_lists(frame[column], report)
    frame["chapter"] = frame["chapter"].astype(np.int64)
    frame["frame"] = frame["frame"].astype(np.int64)
    return frame


def _drop_malformed(frame: pd.DataFrame, report: ReadReport) -> pd.DataFrame:
    bad = frame["_malformed"]
    report.malformed_rows += int(bad.sum())
    return frame.loc[~bad].drop(columns="_malformed").reset_index(drop=True)


def _check_images(
    frame: pd.DataFrame, root: Path, check: ImageCheck, report: ReadReport
) -> pd.Series:
    ok = pd.Series(True, index=frame.index)
    if check == "none":
        return ok
    for idx, rel in frame[CAMERA_FRONT].items():
        path = root / rel
        if not path.is_file():
            ok[idx] = False
            report.missing_images += 1
            report.note(f"missing image {rel}")
        elif check == "decode" and cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is None:
            ok[idx] = False
            report.corrupt_images += 1
            report.note(f"corrupt image {rel}")
    return ok


def _finish(frame: pd.DataFrame, report: ReadReport) -> pd.DataFrame:
    report.rows_kept = len(frame)
    report.rows_without_can = int(frame[list(CAN_COLUMNS)].isna().any(axis=1).sum())
    gps = [c for c in ("gpsLatitude", "gpsLongitude") if c in frame]
    report.rows_without_gps = int(frame[gps].isna().any(axis=1).sum()) if gps else len(frame)
    level = logging.WARNING if report.malformed_rows or report.missing_images else logging.INFO
    log.log(level, report.summary())
    return frame


def read_drive360_csv(
    csv_path: Path | str,
    data_root: Path | str | None = None,
    *,
    can_shift_rows: int = 10,
    speed_unit: SpeedUnit = "kmh",
    image_check: ImageCheck = "exists",
) -> tuple[pd.DataFrame, ReadReport]:
    """Read a real Drive360 CSV (``drive360challenge_train.csv`` and friends).

    In the released CSVs each row's CAN values are those 1 s later; the reader
    undoes that by shifting CAN back ``can_shift_rows`` rows within each
    chapter (0 turns this off), leaving NaN for the first second of a chapter.
    ``speed_unit`` is the unit of ``canSpeed`` in the file; the table has km/h.
    Image paths are relative to ``data_root`` (default: the CSV's folder).
    """
    csv_path = Path(csv_path)
    root = Path(data_root) if data_root is not None else csv_path.parent
    report = ReadReport(source=str(csv_path))
    frame = _read_rows(csv_path, report)
    if frame.empty:
        raise ValueError(f"{csv_path}: no data rows")
    missing = [c for c in (CAMERA_FRONT, *CAN_COLUMNS, "chapter") if c not in frame]
    if missing:
        raise ValueError(f"{csv_path}: not a Drive360 CSV, missing columns {missing}")
    frame["_malformed"] = False
    camera = frame[CAMERA_FRONT].fillna("").str.strip()
    frame_no = camera.str.extract(_FRAME_NUMBER, expand=False)
    no_path = frame_no.isna()
    if no_path.any():
        frame.loc[no_path, "_malformed"] = True
        report.note(f"row {no_path.idxmax()}: cameraFront {camera[no_path.idxmax()]!r} unusable")
    frame[CAMERA_FRONT] = camera
    frame["route"] = camera.str.split("/", n=1).str[0]
    frame["frame"] = pd.to_numeric(frame_no, errors="coerce")
    frame = _parse_typed(frame, ("chapter",), report)
    frame = frame.sort_values(["route", "chapter", "frame"], kind="stable").reset_index(drop=True)
    frame["time"] = frame["frame"] / FRAME_RATE_HZ
    if speed_unit == "mps":
        frame["canSpeed"] = frame["canSpeed"] * 3.6
    elif speed_unit != "kmh":
        raise ValueError(f"speed_unit must be 'kmh' or 'mps', not {speed_unit!r}")
    if can_shift_rows:
        grouped = frame.groupby(["route", "chapter"], sort=False)[list(CAN_COLUMNS)]
        frame[list(CAN_COLUMNS)] = grouped.shift(can_shift_rows)
    frame["image_ok"] = _check_images(frame, root, image_check, report)
    return _finish(frame, report), report


def _parse_lists(column: pd.Series, report: ReadReport) -> pd.Series:
    out = []
    for idx, value in column.items():
        try:
            out.append(parse_heading_list(None if pd.isna(value) else value))
        except ValueError:
            report.note(f"row {idx}: unparseable heading list {value!r}, read as empty")
            out.append(())
    return pd.Series(out, index=column.index, dtype=object)


def read_embedded_route(
    route_dir: Path | str,
    *,
    image_check: ImageCheck = "exists",
    with_ground_truth: bool = False,
    csv_name: str = RECORDING_FILE,
    images_root: Path | str | None = None,
) -> tuple[pd.DataFrame, ReadReport]:
    """Read one embedded route (time-aligned, speed in km/h: nothing to undo).

    ``csv_name`` reads a later stage's table of the same route instead (the
    ``features`` stage's ``annotated.csv``); camera paths are then relative to
    ``images_root`` (default: the folder above ``route_dir``).
    """
    route_dir = Path(route_dir)
    path = route_dir / csv_name
    report = ReadReport(source=str(path))
    frame = _read_rows(path, report)
    if frame.empty:
        raise ValueError(f"{path}: no data rows")
    frame["_malformed"] = False
    frame = _parse_typed(frame, ("time", "chapter", "frame"), report)
    frame = frame.drop(columns=[c for c in ("route", "image_ok") if c in frame])
    frame.insert(0, "route", route_dir.name)
    frame[CAMERA_FRONT] = frame[CAMERA_FRONT].astype(str)
    root = Path(images_root) if images_root is not None else route_dir.parent
    frame["image_ok"] = _check_images(frame, root, image_check, report)
    if with_ground_truth:
        truth = pd.read_csv(route_dir / GROUND_TRUTH_FILE)
        frame = frame.merge(
            truth.drop(columns=["time"]), on=["chapter", "frame"], how="left", validate="1:1"
        )
    return _finish(frame, report), report


def route_info(route_dir: Path | str) -> dict:
    """The route's description written by ``semdrive simulate`` (map, seed, camera, ...)."""
    return json.loads((Path(route_dir) / ROUTE_INFO_FILE).read_text())


def list_routes(root: Path | str) -> list[Path]:
    """Embedded route folders under a recordings root, sorted by name."""
    root = Path(root)
    return sorted(p for p in root.iterdir() if (p / RECORDING_FILE).is_file())


def read_recordings(
    root: Path | str, *, image_check: ImageCheck = "exists", with_ground_truth: bool = False
) -> tuple[pd.DataFrame, ReadReport]:
    """Read every embedded route under ``root`` into one table."""
    routes = list_routes(root)
    if not routes:
        raise FileNotFoundError(f"no recordings ({RECORDING_FILE}) under {root}")
    frames, reports = [], []
    for route in routes:
        frame, report = read_embedded_route(
            route, image_check=image_check, with_ground_truth=with_ground_truth
        )
        frames.append(frame)
        reports.append(report)
    total = reports[0]
    for report in reports[1:]:
        total = total + report
    total.source = str(root)
    return pd.concat(frames, ignore_index=True), total
