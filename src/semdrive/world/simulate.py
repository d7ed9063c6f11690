"""The ``simulate`` stage: map sources -> SUMO -> sensors -> Drive360-layout recordings.

Writes, under ``out_dir``:
``maps/`` (the OSM files a user-side map matcher reads), ``world/`` (SUMO nets
and camera scenes, a build cache), ``recordings/<route>/`` (camera JPEGs,
label PNGs, ``recording.csv``, ``ground_truth.csv``, ``route.json``; with
``world.recovery``, also ``recordings/<route>_recovery/`` of the training routes:
semdrive.world.recovery) and ``simulate_summary.json``. Each route runs in its own
process (libsumo allows one simulation per process) and appears only when it is complete.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import pickle
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from semdrive.io import atomic_path, write_csv, write_json
from semdrive.layout import DataLayout
from semdrive.maps.roadmap import RoadMap
from semdrive.recording.schema import recovery_route_name
from semdrive.recording.writer import RouteWriter
from semdrive.sensors.camera import CameraRenderer, sample_photometric
from semdrive.sensors.can import (
    CanConfig,
    can_speed_kmh,
    steering_reading_deg,
    steering_wheel_angle_deg,
)
from semdrive.sensors.gps import GpsConfig, simulate_gps
from semdrive.sensors.scene import StaticScene
from semdrive.world.ego_speed import HumanDriving
from semdrive.world.ground_truth import (
    DISTANCE_CAP_M,
    OsmPointFeatures,
    distances_along_path,
    junction_ways,
    read_point_features,
)
from semdrive.world.network import net_to_lonlat
from semdrive.world.osm_sources import MapSource, prepare_map
from semdrive.world.path import SmoothPath, smooth_path
from semdrive.world.probes import free_flow_table, probe_run
from semdrive.world.recovery import RecoveryDrive, RecoverySettings, drive_chapter
from semdrive.world.state import WorldFrame
from semdrive.world.traffic import count_red_light_crossings, edge_data_path, simulate_route
from semdrive.world.traffic_settings import TrafficSettings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RouteJob:
    index: int
    route: dict[str, Any]
    world: dict[str, Any]
    map_source: MapSource
    scene_path: Path
    recordings_root: Path
    maps_root: Path


def _frames_to_table(frames: list[WorldFrame]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "time": [f.time_s for f in frames],
            "chapter": [f.chapter for f in frames],
            "driver_profile": [f.driver_profile for f in frames],
            "x": [f.ego_x for f in frames],
            "y": [f.ego_y for f in frames],
            "sumo_heading_rad": [f.ego_heading_rad for f in frames],
            "speed_mps": [f.ego_speed_mps for f in frames],
            "true_latitude": [f.ego_lat for f in frames],
            "true_longitude": [f.ego_lon for f in frames],
            "sumo_edge": [f.ego_edge for f in frames],
            "true_osm_way_id": pd.array([f.osm_way_id for f in frames], dtype="Int64"),
            "speed_limit_kmh": [round(f.ego_speed_limit_mps * 3.6) for f in frames],
            "traffic_light_state": [f.next_signal_state or "" for f in frames],
            "distance_to_traffic_light_m": [
                np.nan if f.next_signal_distance_m is None else f.next_signal_distance_m
                for f in frames
            ],
        }
    )


@dataclass(frozen=True)
class RouteRandomness:
    """The independent random streams of one route, derived from the world seed and the
    route's index alone, so a route comes out the same in any process and order."""

    sensor: np.random.Generator  # CAN steering, CAN speed, then GPS
    render: np.random.Generator  # per-frame camera noise
    lighting: np.random.Generator  # per-chapter photometric settings
    sumo_seed: int
    recovery: np.random.Generator  # the recovery stream's steering noise, then its sensors
    recovery_render: np.random.Generator  # the recovery stream's camera noise

    @classmethod
    def for_route(cls, world_seed: int, index: int) -> RouteRandomness:
        seed_seq = np.random.SeedSequence([world_seed, index])
        # spawned children depend on their index only: the first three are the streams a
        # route had before recovery streams existed, so its recording stays the same
        sensor, render, lighting, recovery, recovery_render = (
            np.random.default_rng(s) for s in seed_seq.spawn(5)
        )
        sumo_seed = int(seed_seq.generate_state(1)[0] % 2**31)
        return cls(sensor, render, lighting, sumo_seed, recovery, recovery_render)


def chapter_lighting(
    rng: np.random.Generator, chapters: Iterable[Any], camera_cfg: Mapping[str, Any]
) -> dict[int, dict[str, float]]:
    """The camera's photometric settings of each chapter of a route: drawn from the route's
    lighting stream (:attr:`RouteRandomness.lighting`), one per chapter in the given order
    (all of the route's chapters, ascending). The closed-loop camera draws them the same way."""
    jitter = float(camera_cfg["photometric_jitter"])
    return {int(c): sample_photometric(rng, jitter) for c in chapters}


def _label_junction_ways(
    table: pd.DataFrame,
    osm_path: Path,
    lat: np.ndarray,
    lon: np.ndarray,
    heading_rad: np.ndarray,
) -> None:
    """SUMO names no OSM way inside a junction: label those frames' ways by geometry."""
    on_junction = table["true_osm_way_id"].isna().to_numpy()
    if not on_junction.any():
        return
    ways = junction_ways(
        RoadMap.from_osm(osm_path), lat[on_junction], lon[on_junction], heading_rad[on_junction]
    )
    labelled = table["true_osm_way_id"].to_numpy(dtype=object)
    labelled[on_junction] = [w if w >= 0 else pd.NA for w in ways]
    table["true_osm_way_id"] = pd.array(labelled, dtype="Int64")


def _drive_path(job: RouteJob, table: pd.DataFrame) -> SmoothPath:
    """SUMO's lane path smoothed as a driver drives it (semdrive.world.path); it replaces the
    table's positions, so camera, CAN and ground truth all see this one path."""
    path = smooth_path(
        table.x.to_numpy(),
        table.y.to_numpy(),
        table.sumo_heading_rad.to_numpy(),
        float(job.world["sensors"]["rate_hz"]),
        HumanDriving.from_config(job.world.get("human_driving")).path,
    )
    table["x"], table["y"] = path.x, path.y
    lon, lat = net_to_lonlat(job.map_source.net_path)(path.x, path.y)
    table["true_latitude"], table["true_longitude"] = lat, lon
    _label_junction_ways(table, job.map_source.osm_path, lat, lon, path.heading_rad)
    return path


def _add_sensor_columns(
    table: pd.DataFrame,
    path: SmoothPath,
    sensors: dict[str, Any],
    osm_path: Path,
    rng: np.random.Generator,
    steering_wheel_deg: np.ndarray | None = None,
) -> None:
    """Add CAN, GPS and ground-truth columns to the route's table, in the recording's
    column order (``rng`` draws CAN steering, CAN speed, then GPS). The CAN steering reads
    the wheel angles the path's curvature needs, or ``steering_wheel_deg`` where given (a
    recovery stream's labelled commands)."""
    can_cfg = CanConfig(**sensors["can"])
    if steering_wheel_deg is None:
        steering = steering_wheel_angle_deg(path.curvature_1pm, can_cfg, sensors["rate_hz"], rng)
    else:
        steering = steering_reading_deg(steering_wheel_deg, can_cfg, rng)
    speed_kmh = can_speed_kmh(table.speed_mps.to_numpy(), can_cfg, rng)
    gps = simulate_gps(
        table.time.to_numpy(),
        table.true_latitude.to_numpy(),
        table.true_longitude.to_numpy(),
        GpsConfig(**sensors["gps"]),
        rng,
    )
    features: OsmPointFeatures = read_point_features(osm_path)
    distances = distances_along_path(
        table.true_latitude.to_numpy(), table.true_longitude.to_numpy(), path.distance_m, features
    )
    table["frame"] = table.groupby("chapter").cumcount()
    table["curvature_1pm"] = path.curvature_1pm
    # bearing: clockwise from north, from the smoothed mathematical heading
    table["true_bearing_deg"] = np.mod(90.0 - np.degrees(path.heading_rad), 360.0)
    tl = table["distance_to_traffic_light_m"]
    table["distance_to_traffic_light_m"] = tl.where(tl <= DISTANCE_CAP_M)
    table["distance_to_intersection_m"] = distances["intersection"]
    table["distance_to_crossing_m"] = distances["crossing"]
    table["distance_to_yield_m"] = distances["yield"]
    table["gps_error_m"] = gps.error_m
    table["gps_new_fix"] = gps.is_fix
    table["gps_outlier"] = gps.is_outlier
    table["gpsLatitude"] = gps.latitude
    table["gpsLongitude"] = gps.longitude
    table["gpsPrecision"] = gps.precision_m
    table["canSteering"] = steering
    table["canSpeed"] = speed_kmh


def _load_renderer(scene_path: Path, camera_cfg: dict[str, Any]) -> CameraRenderer:
    """The camera for a map, from the static scene built once per map (see _scene_file)."""
    with scene_path.open("rb") as handle:
        scene: StaticScene = pickle.load(handle)
    return CameraRenderer.from_config(scene, camera_cfg)


def _render_frames(
    writer: RouteWriter,
    renderer: CameraRenderer,
    frames: list[WorldFrame],
    table: pd.DataFrame,
    path: SmoothPath,
    lighting: dict[int, dict[str, float]],
    rng: np.random.Generator,
) -> tuple[list[str], list[str], float]:
    """Render and write every frame along the driven path; return the camera and label
    image paths and the seconds spent rendering."""
    render_s = 0.0
    cameras: list[str] = []
    labels: list[str] = []
    for i, frame in enumerate(frames):
        t0 = time.perf_counter()
        rgb, label = renderer.render(
            float(path.x[i]),
            float(path.y[i]),
            float(path.heading_rad[i]),
            frame.agents,
            frame.signal_states,
            photometric=lighting[frame.chapter],
            rng=rng,
        )
        render_s += time.perf_counter() - t0
        camera_path, label_path = writer.write_frame(
            frame.chapter, int(table.frame.iat[i]), rgb, label
        )
        cameras.append(camera_path)
        labels.append(label_path)
    return cameras, labels, render_s


def _route_info(
    job: RouteJob, name: str, table: pd.DataFrame, chapters: list[Any], sumo_seed: int
) -> dict[str, Any]:
    """The route's description (``route.json``)."""
    return {
        "route": name,
        "map": job.route["map"],
        "map_file": f"../{job.maps_root.name}/{job.map_source.osm_path.name}",
        "duration_s": float(table.time.iloc[-1] - table.time.iloc[0] + 0.1),
        "frames": len(table),
        "chapters": {
            str(c): str(table.driver_profile[table.chapter == c].iloc[0]) for c in chapters
        },
        "seed": int(job.world["seed"]),
        "sumo_seed": sumo_seed,
        "camera": job.world["sensors"]["camera"],
    }


def _render_and_write(
    job: RouteJob,
    name: str,
    frames: list[WorldFrame],
    table: pd.DataFrame,
    path: SmoothPath,
    lighting: dict[int, dict[str, float]],
    render_rng: np.random.Generator,
    sumo_seed: int,
    **info: Any,
) -> float:
    """Render a route's camera along ``path``, write its recording folder ``name`` (``info``:
    extra ``route.json`` entries); return the rendering seconds."""
    camera_cfg = job.world["sensors"]["camera"]
    renderer = _load_renderer(job.scene_path, camera_cfg)
    chapters = sorted(table.chapter.unique())
    jpeg_quality = int(camera_cfg["jpeg_quality"])
    with RouteWriter(job.recordings_root, name, jpeg_quality=jpeg_quality) as writer:
        cameras, labels, render_s = _render_frames(
            writer, renderer, frames, table, path, lighting, render_rng
        )
        table["cameraFront"] = cameras
        table["cameraFrontLabel"] = labels
        writer.write_tables(
            table, table, {**_route_info(job, name, table, chapters, sumo_seed), **info}
        )
    return render_s


def _recovery_stream(
    job: RouteJob,
    frames: list[WorldFrame],
    table: pd.DataFrame,
    path: SmoothPath,
    lighting: dict[int, dict[str, float]],
    rngs: RouteRandomness,
    settings: RecoverySettings,
    chapters: list[int],
) -> dict[str, Any]:
    """Re-drive ``chapters`` of the route with steering noise (semdrive.world.recovery) and
    write them as the route ``<route>_recovery``, with the recorded traffic; its figures."""
    sensors = job.world["sensors"]
    can, rate_hz = CanConfig(**sensors["can"]), float(sensors["rate_hz"])
    parts, drives = [], []
    for chapter in chapters:
        rows = np.flatnonzero(table.chapter.to_numpy() == chapter)
        speed = table.speed_mps.to_numpy()
        drives.append(drive_chapter(path, rows, speed, rate_hz, settings, can, rngs.recovery))
        parts.append(rows)
    rows = np.concatenate(parts)
    drive = RecoveryDrive.concatenate(drives)
    driven = drive.as_path(path.distance_m[rows])
    stream = _frames_to_table([frames[i] for i in rows])
    stream["x"], stream["y"] = driven.x, driven.y
    lon, lat = net_to_lonlat(job.map_source.net_path)(driven.x, driven.y)
    stream["true_latitude"], stream["true_longitude"] = lat, lon
    stream["true_osm_way_id"] = table["true_osm_way_id"].to_numpy()[rows]
    _add_sensor_columns(
        stream, driven, sensors, job.map_source.osm_path, rngs.recovery, drive.command_wheel_deg
    )
    name = recovery_route_name(job.route["name"])
    render_s = _render_and_write(
        job, name, [frames[i] for i in rows], stream, driven,
        lighting, rngs.recovery_render, rngs.sumo_seed, recovery_of=job.route["name"],
    )  # fmt: skip
    return {"route": name, "chapters": chapters, "frames": len(stream), "render_s": render_s,
            **drive.figures()}  # fmt: skip


def simulate_one_route(job: RouteJob) -> dict[str, Any]:
    """Simulate, sense, render and write one route; return its summary figures."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    world, route = job.world, job.route
    rngs = RouteRandomness.for_route(int(world["seed"]), job.index)

    started = time.perf_counter()
    frames = list(simulate_route(job.map_source, route, world, rngs.sumo_seed))
    if not frames:
        raise RuntimeError(f"route {route['name']}: the simulation produced no frames")
    simulated = time.perf_counter()

    table = _frames_to_table(frames)
    path = _drive_path(job, table)
    _add_sensor_columns(table, path, world["sensors"], job.map_source.osm_path, rngs.sensor)
    chapters = sorted(int(c) for c in table.chapter.unique())
    lighting = chapter_lighting(rngs.lighting, chapters, world["sensors"]["camera"])
    render_s = _render_and_write(
        job, route["name"], frames, table, path, lighting, rngs.render, rngs.sumo_seed
    )
    recovery, settings = None, RecoverySettings.from_config(world.get("recovery"))
    splits = (world.get("pipeline") or {}).get("splits")
    redriven = settings.chapters(route["name"], chapters, splits) if settings else []
    if redriven:
        recovery = _recovery_stream(job, frames, table, path, lighting, rngs, settings, redriven)
    finished = time.perf_counter()
    return {
        "route": route["name"],
        "map": route["map"],
        "frames": len(table),
        "hours": len(table) / world["sensors"]["rate_hz"] / 3600.0,
        "red_light_crossings": count_red_light_crossings(frames),
        "simulation_s": simulated - started,
        "render_s": render_s,
        "total_s": finished - started,
        "recovery": recovery,
    }


def _publish_map(osm_path: Path, maps_root: Path) -> Path:
    """Copy a map's OSM file to ``maps/``: the file the matching stage and users read."""
    target = maps_root / osm_path.name
    if not target.exists() or target.read_bytes() != osm_path.read_bytes():
        with atomic_path(target) as tmp:
            shutil.copyfile(osm_path, tmp)
    return target


def _scene_file(source: MapSource, world_dir: Path, seed: int) -> Path:
    """Build the camera's static scene for a map once; workers unpickle it."""
    path = world_dir / f"{source.name}.scene.pkl"
    if path.exists() and path.stat().st_mtime >= source.net_path.stat().st_mtime:
        return path
    scene = StaticScene.from_files(source.net_path, source.osm_path, seed=seed)
    with atomic_path(path) as tmp, tmp.open("wb") as handle:
        pickle.dump(scene, handle, protocol=pickle.HIGHEST_PROTOCOL)
    return path


def simulate_world(world: dict[str, Any], out_dir: Path | str, workers: int = 2) -> dict[str, Any]:
    """Run the whole embedded world; return (and write) the summary."""
    out_dir = Path(out_dir)
    layout = DataLayout(out_dir)
    maps_root, world_dir, recordings = layout.maps, layout.world, layout.recordings
    for folder in (maps_root, world_dir, recordings):
        folder.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    sources: dict[str, MapSource] = {}
    scenes: dict[str, Path] = {}
    used_maps = {r["map"] for r in world["routes"]}
    for name, spec in world["maps"].items():
        if name not in used_maps:
            continue
        sources[name] = prepare_map(name, spec, world_dir)
        _publish_map(sources[name].osm_path, maps_root)
        scenes[name] = _scene_file(sources[name], world_dir, int(world["seed"]))
    unknown = used_maps - set(sources)
    if unknown:
        raise ValueError(f"routes use maps {sorted(unknown)} that world.maps does not define")
    prepared = time.perf_counter()

    jobs = [
        RouteJob(i, dict(r), world, sources[r["map"]], scenes[r["map"]], recordings, maps_root)
        for i, r in enumerate(world["routes"])
    ]
    jobs.sort(key=lambda j: -float(j.route["duration_s"]))  # longest first packs workers best
    if workers <= 1:
        results = [simulate_one_route(j) for j in jobs]
    else:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            results = list(pool.imap_unordered(simulate_one_route, jobs))
    results.sort(key=lambda r: r["route"])
    splits = (world.get("pipeline") or {}).get("splits")
    recording_start_s = TrafficSettings.from_config(world.get("traffic") or {}).warmup_s
    for name, source in sources.items():
        runs = []
        for r in world["routes"]:
            if r["map"] != name:
                continue
            chapter_s = float(r.get("chapter_s", r["duration_s"]))
            n_chapters = math.ceil(float(r["duration_s"]) / chapter_s)
            path = edge_data_path(source, r["name"])
            runs.append(
                probe_run(path, r["name"], n_chapters, chapter_s, recording_start_s, splits)
            )
        table = free_flow_table(run for run in runs if run is not None)
        write_csv(table, maps_root / f"{name}.freeflow.csv")
    finished = time.perf_counter()
    summary = {
        "world": world["name"],
        "routes": results,
        "hours": sum(r["hours"] for r in results),
        "frames": sum(r["frames"] for r in results),
        "red_light_crossings": sum(r["red_light_crossings"] for r in results),
        "recovery_frames": sum(r["recovery"]["frames"] for r in results if r["recovery"]),
        "prepare_maps_s": prepared - started,
        "wall_s": finished - started,
        "workers": workers,
    }
    write_json(summary, out_dir / "simulate_summary.json")
    return summary
