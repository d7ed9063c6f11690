"""Importing a Drive360 copy (``semdrive simulate world=drive360``): a copy made here from
the tiny world's Helsinki route, written the way the Drive360 release writes it."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from semdrive.cli import main
from semdrive.maps.stages import match_recordings
from semdrive.recording.reader import read_embedded_route


def drive360_copy(tiny_world: Path, out: Path) -> pd.DataFrame:
    """Drive360 layout: one CSV, CAN 1 s (10 rows) ahead per chapter, speed in m/s, image
    paths ``<route>/cameraFront/...`` relative to the copy, plus the city's OSM extract."""
    route = tiny_world / "recordings" / "helsinki_00"
    original = pd.read_csv(route / "recording.csv")
    rows = []
    for _, chapter in original.groupby("chapter"):
        ahead = chapter[["canSteering", "canSpeed"]].shift(-10).ffill()
        rows.append(chapter.assign(canSteering=ahead.canSteering, canSpeed=ahead.canSpeed / 3.6))
    release = pd.concat(rows)[
        ["cameraFront", "gpsLatitude", "gpsLongitude", "canSteering", "canSpeed", "chapter"]
    ]
    (out / "helsinki_00").mkdir(parents=True)
    os.symlink(route / "cameraFront", out / "helsinki_00" / "cameraFront")
    release.iloc[5:6, 0] = "helsinki_00/cameraFront/image/9/img00005.jpg"  # a missing image
    text = release.to_csv(index=False) + "not,a,drive360,row\n"  # and a malformed row
    (out / "drive360challenge_test.csv").write_text(text)
    shutil.copy(tiny_world / "maps" / "helsinki.osm.pbf", out / "city.osm.pbf")
    return original


def test_a_drive360_copy_imports_and_map_matches(tiny_world: Path, tmp_path: Path) -> None:
    original = drive360_copy(tiny_world, tmp_path / "source")
    out = tmp_path / "drive360"
    overrides = [
        "world=drive360", f"world.source_dir={tmp_path / 'source'}", f"out_dir={out}",
        "world.csvs=[drive360challenge_test.csv]", "world.speed_unit=mps",
    ]  # fmt: skip
    assert main(["simulate", *overrides]) == 0
    summary = json.loads((out / "world" / "import_summary.json").read_text())
    assert summary["read_report"]["malformed_rows"] == 1
    assert summary["read_report"]["missing_images"] == 1
    table, report = read_embedded_route(out / "recordings" / "helsinki_00")
    assert len(table) == len(original) and report.missing_images == 1  # kept, flagged
    # the release's shift is undone: frame f has the CAN recorded at f, in km/h
    merged = table.merge(original, on=["chapter", "frame"], suffixes=("", "_true"))
    valid = merged.canSpeed.notna()
    assert valid.mean() > 0.9
    np.testing.assert_allclose(merged.canSpeed[valid], merged.canSpeed_true[valid], atol=1e-6)
    np.testing.assert_allclose(merged.canSteering[valid], merged.canSteering_true[valid])
    matched = match_recordings(out / "recordings", out / "matched")
    assert matched["routes"][0]["route"] == "helsinki_00"
    rows = pd.read_csv(out / "matched" / "helsinki_00.csv")
    assert rows.osm_way_id.notna().mean() > 0.95


def test_a_missing_osm_extract_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "source").mkdir()
    with pytest.raises(FileNotFoundError, match="OSM extract"):
        from semdrive.recording.importer import import_drive360

        import_drive360(
            {"source_dir": tmp_path / "source", "osm_map": "city.osm.pbf", "csvs": []}, tmp_path
        )
