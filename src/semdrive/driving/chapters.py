"""The test chapters a driver drives, read from the recordings: where each starts, the human's
log of it and the route the human drove.

A chapter is the closed-loop episode: the harness runs the recording's world (same map, seeds,
traffic) to the chapter's start, gives the ego to the driver there, in the human's state, and
asks it to drive the human's route for the chapter's duration (and a little more). Everything a
driver is compared with comes from here: the human's positions, steering and speed per 0.1 s.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from semdrive.dataset.shards import SplitSpec
from semdrive.recording.reader import list_routes, read_embedded_route, route_info
from semdrive.world.network import lonlat_to_net


@dataclass(frozen=True)
class TestChapter:
    """One test chapter and the human's drive of it.

    ``human`` has one row per recorded frame: ``time_s`` (since the chapter's start), the pose
    (``x_m``, ``y_m`` in SUMO net metres, ``heading_rad``), ``speed_mps``, ``steering_deg`` and
    ``speed_kmh`` (the CAN bus), ``lat``/``lon``, ``sumo_edge``, and the GPS receiver's error
    ``gps_dx_m``/``gps_dy_m`` with ``gps_new_fix`` (the recording's own GPS realisation, which a
    driver's simulated GPS reuses at the same chapter time).
    """

    route: str
    chapter: int
    route_index: int  # the route's place in ``world.routes`` (its random streams)
    route_spec: Mapping[str, Any]
    map_name: str
    sumo_seed: int
    start_s: float
    human: pd.DataFrame
    sumo_edges: tuple[str, ...]  # the normal edges the human drove, in order

    @property
    def key(self) -> str:
        return f"{self.route}:{self.chapter}"

    @property
    def duration_s(self) -> float:
        return float(self.human["time_s"].iloc[-1]) + 0.1


def driven_edges(edges: Sequence[str]) -> tuple[str, ...]:
    """The normal edges of a per-frame edge column, in order, each run once (junction-internal
    edges, which start with ``:``, are left out)."""
    out: list[str] = []
    for edge in edges:
        edge = str(edge)
        if edge and not edge.startswith(":") and edge != "nan" and (not out or out[-1] != edge):
            out.append(edge)
    return tuple(out)


def _human_log(table: pd.DataFrame, net_path: Path, start_s: float) -> pd.DataFrame:
    to_net = lonlat_to_net(net_path)
    x, y = to_net(table["true_longitude"].to_numpy(), table["true_latitude"].to_numpy())
    gx, gy = to_net(table["gpsLongitude"].to_numpy(), table["gpsLatitude"].to_numpy())
    return pd.DataFrame(
        {
            "time_s": np.round(table["time"].to_numpy() - start_s, 6),
            "frame": table["frame"].to_numpy(),
            "x_m": x,
            "y_m": y,
            "heading_rad": np.radians(90.0 - table["true_bearing_deg"].to_numpy(float)),
            "speed_mps": table["speed_mps"].to_numpy(float),
            "steering_deg": table["canSteering"].to_numpy(float),
            "speed_kmh": table["canSpeed"].to_numpy(float),
            "lat": table["true_latitude"].to_numpy(float),
            "lon": table["true_longitude"].to_numpy(float),
            "sumo_edge": table["sumo_edge"].astype(str).to_numpy(),
            "gps_dx_m": gx - x,
            "gps_dy_m": gy - y,
            "gps_new_fix": table["gps_new_fix"].astype(bool).to_numpy(),
        }
    )


def read_test_chapters(
    recordings: Path | str,
    world: Mapping[str, Any],
    splits: SplitSpec,
    net_path_of: Mapping[str, Path],
    only: Sequence[str] = (),
) -> list[TestChapter]:
    """Every chapter of the test split (``splits.test``: routes or ``route:chapter``) of the
    recordings, in route and chapter order; ``only`` keeps the chapters named there
    (``route:chapter``). ``net_path_of`` maps a map name to its SUMO net."""
    spec_of = {str(r["name"]): (i, r) for i, r in enumerate(world["routes"])}
    chapters: list[TestChapter] = []
    for route_dir in list_routes(recordings):
        name = route_dir.name
        if name not in spec_of:
            continue
        table, _ = read_embedded_route(route_dir, image_check="none", with_ground_truth=True)
        info = route_info(route_dir)
        index, spec = spec_of[name]
        for chapter, rows in table.groupby("chapter", sort=True):
            chapter = int(chapter)
            key = f"{name}:{chapter}"
            if splits.of(name, chapter) != "test" or (only and key not in only):
                continue
            rows = rows.sort_values("frame", kind="stable")
            start_s = float(rows["time"].iloc[0])
            human = _human_log(rows, net_path_of[str(info["map"])], start_s)
            chapters.append(
                TestChapter(
                    route=name,
                    chapter=chapter,
                    route_index=index,
                    route_spec=dict(spec),
                    map_name=str(info["map"]),
                    sumo_seed=int(info["sumo_seed"]),
                    start_s=start_s,
                    human=human,
                    sumo_edges=driven_edges(human["sumo_edge"]),
                )
            )
    missing = sorted(set(only) - {c.key for c in chapters})
    if missing:
        raise ValueError(f"chapters {missing} are not test chapters of {recordings}")
    return chapters


def cut_chapter(chapter: TestChapter, max_s: float | None) -> TestChapter:
    """The chapter's first ``max_s`` seconds (``None``: the whole chapter): the human's log,
    path and edges end at the cut, so completion and the human comparison are judged over the
    same part that is driven (a driver still gets ``time_allowance`` times the cut)."""
    if max_s is None or float(max_s) >= chapter.duration_s:
        return chapter
    if float(max_s) <= 0:
        raise ValueError(f"drive.max_chapter_s must be > 0, not {max_s}")
    human = chapter.human[chapter.human["time_s"] < float(max_s) - 1e-9].reset_index(drop=True)
    return replace(chapter, human=human, sumo_edges=driven_edges(human["sumo_edge"]))
