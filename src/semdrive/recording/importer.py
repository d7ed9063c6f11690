"""Bring your own Drive360 copy: the recordings layout that the later stages read.

``semdrive simulate world=drive360`` runs this instead of the simulator (conf/world/
drive360.yaml). It reads the Drive360 CSVs with :func:`read_drive360_csv` (which undoes the
release's 1 s CAN shift, converts the speed unit, drops and counts malformed rows and flags
missing or corrupt images) and writes, per route, ``recordings/<route>/recording.csv`` and
``route.json`` in the embedded schema, with the route's image folders linked, not copied.
The OSM extract of the user's city goes to ``maps/``: matching and features run on it as on
the embedded world. Drive360 frames restart per chapter; the route's ``time`` runs on over
its chapters with a gap between them, so that the matcher sees one trace per route with
breaks where chapters change.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pandas as pd

from semdrive.io import atomic_dir, write_csv, write_json
from semdrive.layout import DataLayout
from semdrive.recording.reader import FRAME_RATE_HZ, ReadReport, read_drive360_csv
from semdrive.recording.schema import (
    CAMERA_FRONT,
    CAN_COLUMNS,
    GPS_COLUMNS,
    RECORDING_FILE,
    ROUTE_INFO_FILE,
)

log = logging.getLogger(__name__)
CHAPTER_GAP_S = 60.0  # time between chapters of a route: the matcher restarts there
RECORDING_COLUMNS = ("time", "chapter", "frame", CAMERA_FRONT, *GPS_COLUMNS, *CAN_COLUMNS)


def _route_time(rows: pd.DataFrame) -> pd.Series:
    """Seconds since the route's start, running on over its chapters."""
    time = pd.Series(0.0, index=rows.index)
    offset = 0.0
    for _, chapter in rows.groupby("chapter", sort=True):
        local = (chapter["frame"] - chapter["frame"].min()) / FRAME_RATE_HZ
        time[chapter.index] = offset + local
        offset += float(local.max()) + CHAPTER_GAP_S
    return time


def _link_images(source_route: Path, route_dir: Path) -> list[str]:
    """Symlink every folder of the source route (cameraFront, ...) into the route folder."""
    linked = []
    for entry in sorted(source_route.iterdir()):
        if entry.is_dir():
            os.symlink(entry.resolve(), route_dir / entry.name, target_is_directory=True)
            linked.append(entry.name)
    return linked


def import_drive360(world: Mapping[str, Any], out_dir: Path | str) -> dict[str, Any]:
    """Write ``out_dir/{recordings,maps,world}`` from a Drive360 copy; return the summary."""
    source = Path(world["source_dir"])
    osm = source / str(world["osm_map"])
    if not osm.is_file():
        raise FileNotFoundError(
            f"{osm} not found: put the OSM extract (.osm.pbf or .osm) of your Drive360 city "
            "next to the CSVs (conf/world/drive360.yaml: osm_map)"
        )
    frames: list[pd.DataFrame] = []
    report: ReadReport | None = None
    for name in world["csvs"]:
        frame, part = read_drive360_csv(
            source / name,
            source,
            can_shift_rows=int(world.get("can_shift_rows", 10)),
            speed_unit=world.get("speed_unit", "kmh"),
            image_check=world.get("image_check", "exists"),
        )
        frames.append(frame)
        report = part if report is None else report + part
    table = pd.concat(frames, ignore_index=True)
    missing = [c for c in ("gpsLatitude", "gpsLongitude") if c not in table]
    if missing:
        raise ValueError(f"the Drive360 CSVs have no {missing}: map matching needs GPS")
    if "gpsPrecision" not in table:
        table["gpsPrecision"] = float("nan")
    duplicated = table.duplicated(["route", "chapter", "frame"])
    if duplicated.any():
        log.warning("%d rows repeat a (route, chapter, frame): dropped", duplicated.sum())
        table = table[~duplicated]
    out = Path(out_dir)
    layout = DataLayout(out)
    with atomic_dir(layout.maps) as maps:
        shutil.copy2(osm, maps / osm.name)
    routes = []
    with atomic_dir(layout.recordings) as recordings:
        for route, rows in table.groupby("route", sort=True):
            route_dir = recordings / str(route)
            route_dir.mkdir(parents=True)
            rows = rows.sort_values(["chapter", "frame"]).copy()
            rows["time"] = _route_time(rows)
            write_csv(rows[list(RECORDING_COLUMNS)], route_dir / RECORDING_FILE)
            linked = _link_images(source / str(route), route_dir)
            write_json(
                {
                    "route": str(route),
                    "source": "drive360",
                    "map": osm.name.split(".")[0],
                    "map_file": f"../maps/{osm.name}",
                    "frames": len(rows),
                    "chapters": {str(c): "drive360" for c in sorted(rows["chapter"].unique())},
                    "linked_folders": linked,
                },
                route_dir / ROUTE_INFO_FILE,
            )
            routes.append({"route": str(route), "frames": len(rows)})
    summary = {
        "source": "drive360",
        "source_dir": str(source),
        "routes": routes,
        "frames": int(sum(r["frames"] for r in routes)),
        "read_report": asdict(report) if report is not None else {},
        "duplicate_rows_dropped": int(duplicated.sum()),
    }
    with atomic_dir(layout.world) as world_dir:
        write_json(summary, world_dir / "import_summary.json")
    write_json({k: v for k, v in summary.items() if k != "routes"}, out / "simulate_summary.json")
    return summary
