"""The GPS-trace CSV contract of ``semdrive match`` (docs/DESIGN.md, "Road map and map matching").

A trace table has ``time`` (s) and ``lat``/``lon`` (or Drive360's ``gpsLatitude``/
``gpsLongitude``); the matcher adds ``matched_lat, matched_lon, osm_way_id, match_status``.
A row whose own fix is NaN or not a number is never ``matched``: it is ``interpolated`` along
the matched route where a chain covers its time, else ``invalid``. Every call reports how many
rows got each status, and a trace without a single usable fix is an error.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd

from semdrive.maps.match_result import MatchStatus, RowMatch
from semdrive.maps.matching import MapMatcher, MatcherConfig
from semdrive.maps.roadmap import RoadMap

log = logging.getLogger(__name__)
_LAT_COLUMNS = ("lat", "gpsLatitude")
_LON_COLUMNS = ("lon", "gpsLongitude")


def trace_files(
    gps_path: str | os.PathLike[str], out_path: str | os.PathLike[str]
) -> list[tuple[Path, Path]]:
    """(input, output) pairs: one CSV to one file, or every ``*.csv`` of a folder to the same
    name in the output folder (created)."""
    gps = Path(gps_path)
    out = Path(out_path)
    if gps.is_dir():
        inputs = sorted(p for p in gps.iterdir() if p.suffix.lower() == ".csv" and p.is_file())
        if not inputs:
            raise FileNotFoundError(f"no .csv file in {gps}")
        out.mkdir(parents=True, exist_ok=True)
        return [(p, out / p.name) for p in inputs]
    if not gps.is_file():
        raise FileNotFoundError(f"GPS trace not found: {gps}")
    out.parent.mkdir(parents=True, exist_ok=True)
    return [(gps, out)]


@contextmanager
def naming_file(path: Path) -> Iterator[None]:
    """Prefix a ``ValueError`` raised inside with the file it is about (once)."""
    try:
        yield
    except ValueError as error:
        if str(path) in str(error):
            raise
        raise ValueError(f"{path}: {error}") from None


def read_trace_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """A trace CSV as a table; an empty or unparsable file is a ``ValueError`` naming it."""
    try:
        frame = pd.read_csv(path)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not a readable CSV trace ({error})") from None
    if frame.empty:
        raise ValueError(f"{path}: the trace has a header but no rows")
    return frame


def trace_arrays(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``time`` (s), latitude and longitude of a trace table as float arrays (NaN where bad)."""
    lat_col = next((c for c in _LAT_COLUMNS if c in frame.columns), None)
    lon_col = next((c for c in _LON_COLUMNS if c in frame.columns), None)
    if "time" not in frame.columns or lat_col is None or lon_col is None:
        raise ValueError(
            "a GPS trace needs columns 'time', 'lat', 'lon' (or 'gpsLatitude', 'gpsLongitude'); "
            f"got {list(frame.columns)}"
        )
    return tuple(  # type: ignore[return-value]
        pd.to_numeric(frame[c], errors="coerce").to_numpy(np.float64)
        for c in ("time", lat_col, lon_col)
    )


def with_matched_columns(frame: pd.DataFrame, rows: RowMatch) -> pd.DataFrame:
    """A copy of ``frame`` with ``matched_lat, matched_lon, osm_way_id, match_status`` added
    (empty, NaN / <NA>, where a row has no position)."""
    out = frame.reset_index(drop=True).copy()
    have = rows.chain >= 0
    out["matched_lat"] = np.where(have, rows.matched_lat, np.nan)
    out["matched_lon"] = np.where(have, rows.matched_lon, np.nan)
    out["osm_way_id"] = pd.array(np.where(have, rows.osm_way_id, 0), dtype="Int64")
    out.loc[~have, "osm_way_id"] = pd.NA
    out["match_status"] = [MatchStatus(s).name.lower() for s in rows.status]
    return out


def match_frame(matcher: MapMatcher, frame: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, int]]:
    """The trace table with the matched columns, and its rows per status.

    Consecutive rows holding the same fix are matched once and every row is interpolated by its
    own time, so 1 Hz traces and 10 Hz held-fix recordings both work. Other columns are kept.
    """
    _, rows = matcher.match_held_fixes(*trace_arrays(frame))
    return with_matched_columns(frame, rows), rows.status_counts()


def match_csv(
    map_path: str | os.PathLike[str],
    gps_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    config: MatcherConfig | None = None,
) -> dict[Path, dict[str, int]]:
    """The ``semdrive match`` contract: match one CSV, or every ``*.csv`` of a folder.

    The map is loaded and the shortest-path table built once. With a folder, ``out_path`` is a
    folder (created if needed) receiving one output per input under the same name. Returns the
    rows per status of every written file.
    """
    pairs = trace_files(gps_path, out_path)
    matcher = MapMatcher(RoadMap.from_osm(map_path), config)
    written: dict[Path, dict[str, int]] = {}
    for src, dst in pairs:
        with naming_file(src):
            table, counts = match_frame(matcher, read_trace_csv(src))
        table.to_csv(dst, index=False)
        log.info("%s: rows %s", src, counts)
        written[dst] = counts
    return written
