"""Free-flow speed per OSM way from the simulated probe traffic (SUMO edge data).

HERE derives its free-flow speed from probe vehicles in uncongested periods.
The embedded world does the same with its own traffic: SUMO writes every
edge's mean speed per minute, intervals with a high occupancy (queues) are
left out, and the rest is averaged per OSM way, weighted by the vehicle
seconds driven. The table goes to ``maps/<map>.freeflow.csv`` beside the map,
where the ``features`` stage finds it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from semdrive.world.network import osm_way_id_of_edge

MAX_OCCUPANCY_PCT = 10.0  # an interval above this is congested, not free flow


def read_edge_data(path: Path) -> pd.DataFrame:
    """The ``<edge>`` records of a SUMO edgeData file: edge, speed_mps, occupancy, sampled_s."""
    rows = []
    for _, element in ET.iterparse(path, events=("end",)):
        if element.tag == "edge" and "speed" in element.attrib:
            rows.append(
                (
                    element.get("id"),
                    float(element.get("speed")),
                    float(element.get("occupancy", 0.0)),
                    float(element.get("sampledSeconds", 0.0)),
                )
            )
        element.clear()
    return pd.DataFrame(rows, columns=["edge", "speed_mps", "occupancy", "sampled_s"])


def free_flow_table(
    edge_data_files: Iterable[Path], max_occupancy_pct: float = MAX_OCCUPANCY_PCT
) -> pd.DataFrame:
    """Per OSM way: free-flow speed (km/h) and the vehicle seconds it rests on."""
    frames = [read_edge_data(p) for p in edge_data_files if Path(p).is_file()]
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
