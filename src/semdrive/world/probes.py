"""Free-flow speed per OSM way from the simulated probe traffic (SUMO edge data).

HERE derives its free-flow speed from probe vehicles in uncongested periods.
The embedded world does the same with its own traffic: SUMO writes every
edge's mean speed per 10 s, intervals with a high occupancy (queues) are
left out, and the rest is averaged per OSM way, weighted by the vehicle
seconds driven. Only training traffic counts: the minutes of a route's run that overlap a
chapter held out for validation or test (``pipeline.splits``; a held-out route: all of its
run) give no probe data, so no map feature carries what the traffic of an evaluation chapter
did. The table goes to ``maps/<map>.freeflow.csv`` beside the map, where the ``features``
stage finds it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from semdrive.world.network import osm_way_id_of_edge

MAX_OCCUPANCY_PCT = 10.0  # an interval above this is congested, not free flow


@dataclass(frozen=True)
class ProbeRun:
    """One route's edge data and the SUMO-time windows (s) whose traffic must not count."""

    edge_data: Path
    excluded_s: tuple[tuple[float, float], ...] = ()


def read_edge_data(path: Path) -> pd.DataFrame:
    """The ``<edge>`` records of a SUMO edgeData file: edge, speed_mps, occupancy, sampled_s,
    and their interval's begin_s and end_s (SUMO time)."""
    rows = []
    begin = end = math.nan
    for event, element in ET.iterparse(path, events=("start", "end")):
        if event == "start":
            if element.tag == "interval":
                begin, end = float(element.get("begin", "nan")), float(element.get("end", "nan"))
            continue
        if element.tag == "edge" and "speed" in element.attrib:
            rows.append(
                (
                    element.get("id"),
                    float(element.get("speed")),
                    float(element.get("occupancy", 0.0)),
                    float(element.get("sampledSeconds", 0.0)),
                    begin,
                    end,
                )
            )
        element.clear()
    columns = ["edge", "speed_mps", "occupancy", "sampled_s", "begin_s", "end_s"]
    return pd.DataFrame(rows, columns=columns)


def held_out(splits: Mapping[str, Sequence[str]] | None) -> set[str]:
    """The held-out entries of ``pipeline.splits`` (split -> routes ``"name"`` or chapters
    ``"name:chapter"``), of every split."""
    return {str(entry) for names in (splits or {}).values() for entry in names or ()}


def probe_run(
    edge_data: Path,
    route: str,
    n_chapters: int,
    chapter_s: float,
    recording_start_s: float,
    splits: Mapping[str, Sequence[str]] | None,
) -> ProbeRun | None:
    """The part of a route's run that may feed the free-flow table: None for a held-out route
    (``splits``: split -> routes ``"name"`` or chapters ``"name:chapter"``), else the run with
    its held-out chapters' windows excluded (chapter k of the recording covers SUMO time
    ``recording_start_s + [k, k + 1) * chapter_s``)."""
    held = held_out(splits)
    if route in held:
        return None
    windows = tuple(
        (recording_start_s + k * chapter_s, recording_start_s + (k + 1) * chapter_s)
        for k in range(n_chapters)
        if f"{route}:{k}" in held
    )
    return ProbeRun(Path(edge_data), windows)


def _outside(data: pd.DataFrame, windows: Sequence[tuple[float, float]]) -> pd.DataFrame:
    """The intervals that overlap none of the windows."""
    keep = pd.Series(True, index=data.index)
    for start, stop in windows:
        keep &= (data.end_s <= start) | (data.begin_s >= stop)
    return data[keep]


def free_flow_table(
    runs: Iterable[ProbeRun], max_occupancy_pct: float = MAX_OCCUPANCY_PCT
) -> pd.DataFrame:
    """Per OSM way: free-flow speed (km/h) and the vehicle seconds it rests on."""
    frames = [
        _outside(read_edge_data(run.edge_data), run.excluded_s)
        for run in runs
        if run.edge_data.is_file()
    ]
    columns = ["osm_way_id", "free_flow_kmh", "sampled_s"]
    if not frames:
        return pd.DataFrame(columns=columns)
    data = pd.concat(frames, ignore_index=True)
    data = data[(data.occupancy <= max_occupancy_pct) & (data.sampled_s > 0)]
    data["osm_way_id"] = data["edge"].map(osm_way_id_of_edge)
    data = data.dropna(subset=["osm_way_id"])
    data["weighted"] = data.speed_mps * data.sampled_s
    grouped = data.groupby(data.osm_way_id.astype("int64"))
    table = pd.DataFrame(
        {
            "free_flow_kmh": grouped.weighted.sum() / grouped.sampled_s.sum() * 3.6,
            "sampled_s": grouped.sampled_s.sum(),
        }
    ).reset_index()
    return table.loc[:, columns].round({"free_flow_kmh": 2, "sampled_s": 1})
