"""The pipeline stages ``matching`` and ``features`` over a folder of recordings.

``matching`` reads ``<data>/recordings/<route>/`` (the recording CSV and the
map named in ``route.json``) and writes ``<data>/matched/``: per route the
docs/DESIGN.md ``MATCHED.csv`` contract (one row per 10 Hz row) extended with the
chain and route coordinate of each row, and ``<route>.chains.json`` with the
edge sequence of every matched chain. ``features`` reads those files and
writes ``<data>/annotated/<route>/annotated.csv`` (the recording plus the
``here*`` columns and the render paths) and the renders in the Drive360
layout ``<data>/annotated/<route>/{here,tomtom}/image/<chapter>/imgNNNNN.png``.
Each stage replaces its whole output folder atomically.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from semdrive.io import atomic_dir, write_csv, write_json
from semdrive.maps.annotate import AnnotateConfig, annotate_recording, to_csv_frame
from semdrive.maps.matching import MapMatcher, MatcherConfig
from semdrive.maps.render import RenderConfig
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.route import RouteTrack
from semdrive.maps.trace_csv import with_matched_columns
from semdrive.recording.reader import list_routes, read_embedded_route, route_info
from semdrive.recording.schema import ANNOTATED_FILE

log = logging.getLogger(__name__)
STANDING_KMH = 2.0  # CAN speed below which the matcher may merge fixes of a standing car
MATCHED_COLUMNS = (
    "route", "chapter", "frame", "time", "gpsLatitude", "gpsLongitude",
    "matched_lat", "matched_lon", "osm_way_id", "match_status", "chain", "route_position_m",
)  # fmt: skip


class _Maps:
    """Road maps (and matchers) loaded once per OSM file, shared by all routes on it."""

    def __init__(self, matcher_config: MatcherConfig | None = None) -> None:
        self.matcher_config = matcher_config
        self._maps: dict[Path, RoadMap] = {}
        self._matchers: dict[Path, MapMatcher] = {}

    def road_map(self, path: Path) -> RoadMap:
        path = path.resolve()
        if path not in self._maps:
            self._maps[path] = RoadMap.from_osm(path)
        return self._maps[path]

    def matcher(self, path: Path) -> MapMatcher:
        path = path.resolve()
        if path not in self._matchers:
            self._matchers[path] = MapMatcher(self.road_map(path), self.matcher_config)
        return self._matchers[path]


def _map_path(route_dir: Path) -> Path:
    return (route_dir.parent / route_info(route_dir)["map_file"]).resolve()


def match_recordings(
    recordings_root: Path | str, out_dir: Path | str, matcher_config: MatcherConfig | None = None
) -> dict[str, Any]:
    """Map-match every route of a recordings folder; return the summary."""
    maps = _Maps(matcher_config)
    routes: list[dict[str, Any]] = []
    with atomic_dir(out_dir) as tmp:
        for route_dir in list_routes(recordings_root):
            table, _ = read_embedded_route(route_dir, image_check="none")
            matcher = maps.matcher(_map_path(route_dir))
            started = time.perf_counter()
            result, rows = matcher.match_held_fixes(
                table["time"].to_numpy(),
                table["gpsLatitude"].to_numpy(),
                table["gpsLongitude"].to_numpy(),
                stationary=(table["canSpeed"] < STANDING_KMH).to_numpy(),
            )
            match_s = time.perf_counter() - started
            out = with_matched_columns(table, rows)
            have = rows.chain >= 0
            out["chain"] = rows.chain
            out["route_position_m"] = rows.route_position_m
            name = route_dir.name
            write_csv(out.loc[:, list(MATCHED_COLUMNS)], tmp / f"{name}.csv")
            chains = {
                "map_file": str(_map_path(route_dir)),
                "map_edges": int(matcher.road_map.n_edges),
                "chains": [r.edges.tolist() for r in result.routes],
            }
            write_json(chains, tmp / f"{name}.chains.json")
            fixes = len(result)
            routes.append(
                {
                    "route": name,
                    "fixes": fixes,
                    "fixes_per_s": round(fixes / max(match_s, 1e-9)),
                    "rows_matched_share": round(float(have.mean()), 4),
                    "rows": rows.status_counts(),
                    "chains": len(result.routes),
                }
            )
            log.info("matched %s: %s", name, routes[-1])
        rows_by_status = (
            {status: sum(r["rows"][status] for r in routes) for status in routes[0]["rows"]}
            if routes
            else {}
        )
        summary = {
            "routes": routes,
            "fixes": sum(r["fixes"] for r in routes),
            "rows": rows_by_status,
        }
        write_json(summary, tmp / "matching_summary.json")
    return summary


def read_free_flow(path: Path | None) -> dict[int, float] | None:
    """The probe table (OSM way id -> free-flow km/h) the simulator wrote, if any."""
    if path is None or not path.is_file():
        return None
    table = pd.read_csv(path)
    return dict(
        zip(table["osm_way_id"].astype(int), table["free_flow_kmh"].astype(float), strict=True)
    )


def annotate_recordings(
    recordings_root: Path | str,
    matched_dir: Path | str,
    out_dir: Path | str,
    *,
    render_size_px: int = 96,
    free_flow_by_map: Mapping[str, Path] | None = None,
) -> dict[str, Any]:
    """Semantic features and renders for every matched route; return the summary."""
    maps = _Maps()
    matched_dir = Path(matched_dir)
    config = AnnotateConfig(render=replace(RenderConfig(), size_px=int(render_size_px)))
    routes: list[dict[str, Any]] = []
    with atomic_dir(out_dir) as tmp:
        for route_dir in list_routes(recordings_root):
            name = route_dir.name
            chains = json.loads((matched_dir / f"{name}.chains.json").read_text())
            road_map = maps.road_map(Path(chains["map_file"]))
            if road_map.n_edges != chains["map_edges"]:
                raise ValueError(f"{name}: the map changed since matching; rerun matching")
            matched = pd.read_csv(matched_dir / f"{name}.csv")
            table, _ = read_embedded_route(route_dir, image_check="none")
            track = RouteTrack.from_chains(
                road_map,
                [np.asarray(c, dtype=np.int64) for c in chains["chains"]],
                matched["chain"].to_numpy(),
                matched["route_position_m"].to_numpy(),
            )
            free_flow = read_free_flow((free_flow_by_map or {}).get(route_info(route_dir)["map"]))
            started = time.perf_counter()
            annotated = annotate_recording(
                road_map, table, track, tmp, name, free_flow, config=config
            )
            elapsed = time.perf_counter() - started
            write_csv(to_csv_frame(annotated), tmp / name / ANNOTATED_FILE)
            routes.append(
                {
                    "route": name,
                    "rows": len(annotated),
                    "rows_per_s": round(len(annotated) / max(elapsed, 1e-9)),
                    "unmatched_rows": int(annotated.attrs.get("unmatched_rows", 0)),
                    "free_flow_from_probes": free_flow is not None,
                }
            )
            log.info("annotated %s: %s", name, routes[-1])
        summary = {"routes": routes, "rows": sum(r["rows"] for r in routes)}
        write_json(summary, tmp / "features_summary.json")
    return summary
