"""The ``drive`` stage: one driver over every test chapter of a world, scored.

Writes ``<drive.out_root>/<driver>/`` atomically: ``steps.parquet`` (one row per 0.1 s),
``events.parquet`` (collisions, red lights, lane departures, off-road, interventions),
``metrics.json`` (per chapter and in total; a DVC metrics file), ``plots/<route>_<chapter>.png``
(bird's-eye: the driver's path against the human's) and, for a model, ``drive.mp4`` (the first
chapter's first frames). A model's metrics also go into its training's MLflow run as
``drive/<metric>``. Chapters run in parallel processes, one libsumo each.
"""

from __future__ import annotations

import functools
import logging
import math
import multiprocessing as mp
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from semdrive.dataset.shards import SplitSpec
from semdrive.driving.camera_view import CameraView
from semdrive.driving.chapters import TestChapter, read_test_chapters
from semdrive.driving.drivers import REFERENCE_DRIVERS, ModelDriver, Reference, load_model_driver
from semdrive.driving.harness import (
    ChapterDrive,
    DriveLog,
    DriveSettings,
    DriveWorld,
    map_files,
    run_to_start,
)
from semdrive.driving.pictures import DriveVideo, plot_chapter
from semdrive.driving.route_view import RouteView, planned_route
from semdrive.driving.scores import ScoreConfig, total_metrics
from semdrive.io import atomic_dir, write_json
from semdrive.layout import DataLayout
from semdrive.perception.cache import CACHE_FILE, CacheSpec
from semdrive.perception.segmentation import FrozenSegmentation, load_segmentation
from semdrive.sensors.camera import sample_photometric
from semdrive.world.osm_sources import MapSource
from semdrive.world.simulate import RouteRandomness
from semdrive.world.traffic import Simulation

log = logging.getLogger(__name__)

#: SUMO reports a collision only where vehicles touch (by default a gap below the follower's
#: minGap counts), on junctions too; with ``--collision.action warn`` (the world's) it only
#: reports, so the traffic is the recording's either way.
SUMO_COLLISION_OPTIONS = ("--collision.mingap-factor", "0", "--collision.check-junctions", "true")


@dataclass(frozen=True)
class ChapterJob:
    """Everything a worker process needs to drive one chapter."""

    chapter: TestChapter
    cfg: dict[str, Any]  # the resolved drive config (plain containers)
    scratch_dir: Path
    video_frames: int


def driver_name(cfg: DictConfig) -> str:
    """The folder name of a drive: the experiment's name, or the reference driver's."""
    if cfg.driver == "model":
        if "experiment" not in cfg:
            raise ValueError("driver=model needs +experiment=<name> (or driver=human|sumo)")
        return str(cfg.experiment.name)
    if cfg.driver not in REFERENCE_DRIVERS:
        raise ValueError(f"driver must be model, human or sumo, not {cfg.driver!r}")
    return str(cfg.driver)


# ---- per process: the world's parts, loaded once ------------------------------------------

_WORLDS: dict[str, DriveWorld] = {}
_DRIVERS: dict[str, Any] = {}


def _drive_world(cfg: Mapping[str, Any], map_name: str) -> DriveWorld:
    if map_name not in _WORLDS:
        _WORLDS[map_name] = DriveWorld(DataLayout(cfg["data_dir"]), map_name, cfg["world"])
    return _WORLDS[map_name]


def _driver(cfg: Mapping[str, Any]) -> Any:
    key = str(cfg["driver"])
    if key not in _DRIVERS:
        if key == "model":
            every = int(cfg["drive"]["perceive_every_n_steps"])
            _DRIVERS[key] = load_model_driver(OmegaConf.create(cfg), every)
        else:
            _DRIVERS[key] = Reference(key)
    return _DRIVERS[key]


def _camera_view(cfg: Mapping[str, Any], world: DriveWorld, chapter: TestChapter, driver: Any):
    """The driver's camera with the recording's lighting of the chapter, or None."""
    if not driver.camera_keys:
        return None
    world_cfg = cfg["world"]
    camera_cfg = world_cfg["sensors"]["camera"]
    rngs = RouteRandomness.for_route(int(world_cfg["seed"]), chapter.route_index)
    spec = chapter.route_spec
    chapters = range(math.ceil(float(spec["duration_s"]) / float(spec["chapter_s"])))
    lighting = {c: sample_photometric(rngs.lighting, float(camera_cfg["photometric_jitter"]))
                for c in chapters}  # fmt: skip
    perception = Path(cfg["data"]["perception_dir"])
    info = pd.read_json(perception / CACHE_FILE, typ="series")
    spec = CacheSpec(
        image_size=tuple(info["spec"]["image_size"]),
        feature_grid=tuple(info["spec"]["feature_grid"]),
        mask_size=tuple(info["spec"]["mask_size"]),
    )
    segmentation = _segmentation(str(cfg["segmentation_checkpoint"]))
    return CameraView(
        world.camera, lighting.get(chapter.chapter, {}), rngs.render, keys=driver.camera_keys,
        segmentation=segmentation, spec=spec, jpeg_quality=int(camera_cfg["jpeg_quality"]),
        rate_hz=float(world_cfg["sensors"]["rate_hz"]),
    )  # fmt: skip


@functools.lru_cache(maxsize=1)
def _segmentation(checkpoint: str) -> FrozenSegmentation:
    """The frozen segmentation network, loaded once per process."""
    return load_segmentation(Path(checkpoint))


def _route_view(cfg: Mapping[str, Any], world: DriveWorld, chapter: TestChapter, driver: Any):
    if not driver.route_keys:
        return None
    human = chapter.human
    path = planned_route(
        world.road_map, world.matcher, human["time_s"].to_numpy(), human["lat"].to_numpy(),
        human["lon"].to_numpy(),
    )  # fmt: skip
    return RouteView(
        world.road_map, path, world.free_flow, _features_render_px(cfg, chapter),
        int(cfg["size"]["map_size"]),
    )  # fmt: skip


def _features_render_px(cfg: Mapping[str, Any], chapter: TestChapter) -> int:
    """The size the features stage drew its renders at (the models saw them resized)."""
    folder = DataLayout(cfg["data_dir"]).annotated / chapter.route / "here"
    png = next(folder.rglob("*.png"), None)
    image = None if png is None else cv2.imread(str(png))
    if image is None:
        raise FileNotFoundError(f"no readable render under {folder}: run the features stage")
    return int(image.shape[0])


def drive_job(job: ChapterJob) -> tuple[str, DriveLog]:
    """Drive one chapter (in its own process: libsumo runs one simulation per process)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    cfg, chapter = job.cfg, job.chapter
    torch.set_num_threads(int(cfg["drive"]["torch_threads"]))
    started = time.perf_counter()
    world = _drive_world(cfg, chapter.map_name)
    driver = _driver(cfg)
    if isinstance(driver, ModelDriver):
        driver.reset()
    data = DataLayout(cfg["data_dir"])
    net, _, osm = map_files(data, chapter.map_name)
    source = MapSource(chapter.map_name, "prepared", osm, osm, net, job.scratch_dir)
    sim = Simulation(
        source, chapter.route_spec, cfg["world"], chapter.sumo_seed, SUMO_COLLISION_OPTIONS
    )
    frames = None
    try:
        frames = run_to_start(sim, chapter)
        ready = time.perf_counter()
        drive = ChapterDrive(
            sim, chapter, driver, world, DriveSettings.from_config(cfg["drive"]),
            _camera_view(cfg, world, chapter, driver), _route_view(cfg, world, chapter, driver),
            job.video_frames,
        )  # fmt: skip
        result = drive.run()
    finally:
        if frames is not None:
            frames.close()
        sim.close()
    result.seconds["setup_s"] = ready - started
    log.info("%s %s: %s", driver_name_of(cfg), chapter.key, result.seconds)
    return chapter.key, result


def driver_name_of(cfg: Mapping[str, Any]) -> str:
    return str(cfg["experiment"]["name"]) if cfg["driver"] == "model" else str(cfg["driver"])


# ---- the stage ----------------------------------------------------------------------------


def _chapters(cfg: DictConfig) -> list[TestChapter]:
    data = DataLayout(cfg.data_dir)
    splits = cfg.world.pipeline.splits
    spec = SplitSpec(tuple(splits.get("val") or ()), tuple(splits.get("test") or ()))
    nets = {name: data.world / f"{name}.net.xml" for name in cfg.world.maps}
    world = OmegaConf.to_container(cfg.world, resolve=True)
    return read_test_chapters(data.recordings, world, spec, nets, tuple(cfg.drive.chapters))


def _run_jobs(jobs: list[ChapterJob], workers: int) -> dict[str, DriveLog]:
    if workers <= 1 or len(jobs) == 1:
        return dict(drive_job(j) for j in jobs)
    with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        return dict(pool.imap_unordered(drive_job, jobs))


def _write_outputs(
    tmp: Path, name: str, cfg: DictConfig, logs: dict[str, DriveLog], chapters: list[TestChapter]
) -> dict[str, Any]:
    steps = pd.DataFrame([row for c in chapters for row in logs[c.key].steps])
    events = pd.DataFrame(
        [e for c in chapters for e in logs[c.key].events],
        columns=["route", "chapter", "time_s", "x_m", "y_m", "kind", "detail"],
    )
    steps.to_parquet(tmp / "steps.parquet", index=False)
    events.to_parquet(tmp / "events.parquet", index=False)
    metrics = total_metrics(steps, events, ScoreConfig.from_config(cfg.drive.score))
    is_model = cfg.driver == "model"
    metrics = {
        "driver": name,
        "kind": "model" if is_model else "reference",
        "experiment": name if is_model else None,
        "seed": int(cfg.seed) if is_model else None,
        **metrics,
        "seconds": {c.key: logs[c.key].seconds for c in chapters},
    }
    write_json(metrics, tmp / "metrics.json")
    if cfg.drive.plots:
        (tmp / "plots").mkdir()
        for c in chapters:
            rows = steps[(steps.route == c.route) & (steps.chapter == c.chapter)]
            hits = events[(events.route == c.route) & (events.chapter == c.chapter)]
            plot_chapter(rows, hits, tmp / "plots" / f"{c.route}_{c.chapter}.png",
                         f"{name}, {c.key}")  # fmt: skip
    video = logs[chapters[0].key].video
    if video:
        fps = float(cfg.world.sensors.rate_hz) / int(cfg.drive.perceive_every_n_steps)
        with DriveVideo(tmp / "drive.mp4", fps=fps, max_frames=len(video)) as writer:
            for frame in video:
                writer.add(**frame)
    return metrics


def _log_to_mlflow(cfg: DictConfig, metrics: Mapping[str, Any]) -> None:
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    from semdrive.experiment import read_run_id

    run_id = read_run_id(cfg.checkpoint_dir)
    if run_id is None:
        log.warning("no MLflow run id in %s: drive metrics not logged", cfg.checkpoint_dir)
        return
    now = int(time.time() * 1000)
    values = [Metric(f"drive/{k}", float(v), now, 0) for k, v in metrics["total"].items()
              if isinstance(v, int | float) and v == v]  # fmt: skip
    MlflowClient(tracking_uri=cfg.mlflow.tracking_uri).log_batch(run_id, metrics=values)


def drive_stage(cfg: DictConfig) -> dict[str, Any]:
    """Drive every test chapter with the configured driver; write and return the metrics."""
    name = driver_name(cfg)
    chapters = _chapters(cfg)
    if not chapters:
        raise ValueError(f"{cfg.data_dir}: the world has no test chapters to drive")
    out_dir = Path(cfg.drive.out_root) / name
    if cfg.driver != "model":  # no experiment: nothing of a checkpoint to resolve
        with open_dict(cfg):
            del cfg["checkpoint_dir"]
    plain = OmegaConf.to_container(cfg, resolve=True)
    with atomic_dir(out_dir) as tmp:
        scratch = tmp / ".sumo"
        video = int(cfg.drive.video_frames) if cfg.driver == "model" else 0
        jobs = [
            ChapterJob(c, plain, scratch / f"{c.route}_{c.chapter}", video if i == 0 else 0)
            for i, c in enumerate(chapters)
        ]
        started = time.perf_counter()
        logs = _run_jobs(jobs, int(cfg.drive.workers))
        metrics = _write_outputs(tmp, name, cfg, logs, chapters)
        metrics["wall_s"] = round(time.perf_counter() - started, 1)
        write_json(metrics, tmp / "metrics.json")
        shutil.rmtree(scratch, ignore_errors=True)
    if cfg.driver == "model":
        _log_to_mlflow(cfg, metrics)
    log.info("%s: %s", name, {k: metrics["total"][k] for k in
             ("route_completion_pct", "autonomy_pct", "driving_score")})  # fmt: skip
    return metrics
