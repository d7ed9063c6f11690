"""The ``drive`` stage: one driver over every test chapter of a world, scored.

Writes ``<drive.out_root>/<driver>/`` atomically: ``steps.parquet`` (one row per 0.1 s),
``events.parquet`` (collisions, red lights, lane departures, off-road, interventions),
``metrics.json`` (per chapter and in total; a DVC metrics file), ``plots/<route>_<chapter>.png``
(bird's-eye: the driver's path against the human's) and, for a model, ``drive.mp4`` (the first
chapter's first frames). A model's metrics also go into its training's MLflow run as
``drive/<metric>``.

Chapters run in worker processes, one libsumo each, through
:func:`semdrive.driving.pool.run_isolated`: a worker that dies (a segmentation fault in
libsumo, the OOM killer) costs its chapter one attempt, the chapter is retried once in a fresh
process, and a chapter lost twice is recorded ``failed``, named in the log, left out of the
scores and counted in ``metrics.json`` (``outcomes``, ``chapters_retried``,
``chapters_failed``), so the stage always ends. Workers persist across chapters and keep what
they loaded (the maps, the SUMO net, the segmentation network, the model) in module globals.

Fault injection (tests): ``drive.fault_injection: {chapter: "<route>:<chapter>", step: k,
attempts: [1]}`` makes the worker driving that chapter end itself (SIGKILL, as a segfault
would) before drive step ``k`` on the listed attempts; ``chapter: null`` (the default) is off.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from semdrive.config import known_values
from semdrive.dataset.shards import SplitSpec
from semdrive.driving.camera_view import CameraView
from semdrive.driving.chapters import TestChapter, cut_chapter, read_test_chapters
from semdrive.driving.drivers import (
    COMMAND_DRIVERS,
    REFERENCE_DRIVERS,
    ModelDriver,
    Reference,
    command_driver,
    load_model_driver,
)
from semdrive.driving.expert import ExpertDriver
from semdrive.driving.harness import (
    ChapterDrive,
    DriveLog,
    DriveSettings,
    DriveWorld,
    run_to_start,
)
from semdrive.driving.pictures import DriveVideo, plot_chapter
from semdrive.driving.pool import Outcome, crash_here, run_isolated
from semdrive.driving.route_view import RouteView, planned_route
from semdrive.driving.scores import ScoreConfig, total_metrics
from semdrive.driving.vehicle import VehicleConfig
from semdrive.experiment import log_run_metrics
from semdrive.io import atomic_dir, write_json
from semdrive.layout import DataLayout
from semdrive.perception.cache import CACHE_FILE, CacheSpec
from semdrive.perception.segmentation import FrozenSegmentation, load_segmentation
from semdrive.world.osm_sources import MapSource
from semdrive.world.simulate import RouteRandomness, chapter_lighting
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
    cache_spec: CacheSpec | None = None  # the perception cache's layout (camera models)


@dataclass(frozen=True)
class FaultInjection:
    """``drive.fault_injection``: kill the worker of ``chapter`` before drive step ``step``
    (0 where null) on the listed ``attempts``: how the tests make libsumo's segfault."""

    chapter: str | None = None
    step: int | None = None
    attempts: tuple[int, ...] = field(default=(1,))

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> FaultInjection:
        cfg = known_values(cls, cfg, "drive.fault_injection")
        chapter = cfg.get("chapter")
        step = cfg.get("step")
        return cls(
            None if chapter is None else str(chapter),
            None if step is None else int(step),
            tuple(int(a) for a in (cfg.get("attempts") or (1,))),
        )

    def hook(self, chapter_key: str, attempt: int) -> Callable[[int], None] | None:
        """The step hook of this chapter's attempt, or None (no fault here)."""
        if self.chapter != chapter_key or attempt not in self.attempts:
            return None
        return functools.partial(_crash_at, self.step or 0)


def _crash_at(step: int, k: int) -> None:
    if k == step:
        log.warning("fault injection: this worker ends itself at drive step %d", k)
        crash_here()


def driver_name(cfg: DictConfig) -> str:
    """The folder name of a drive: the experiment's name, or the reference driver's."""
    if cfg.driver == "model":
        if "experiment" not in cfg:
            raise ValueError(
                "driver=model needs +experiment=<name> (or another driver=, conf/drive.yaml)"
            )
        return str(cfg.experiment.name)
    if cfg.driver not in (*REFERENCE_DRIVERS, *COMMAND_DRIVERS):
        known = ", ".join(("model", *REFERENCE_DRIVERS, *COMMAND_DRIVERS))
        raise ValueError(f"driver must be one of {known}, not {cfg.driver!r}")
    return str(cfg.driver)


# ---- per process: the world's parts, loaded once ------------------------------------------

_WORLDS: dict[str, DriveWorld] = {}
_DRIVERS: dict[str, Any] = {}


def _drive_world(cfg: Mapping[str, Any], map_name: str) -> DriveWorld:
    if map_name not in _WORLDS:
        _WORLDS[map_name] = DriveWorld(DataLayout(cfg["paths"]["data_dir"]), map_name, cfg["world"])
    return _WORLDS[map_name]


def _driver(cfg: Mapping[str, Any]) -> Any:
    key = str(cfg["driver"])
    if key not in _DRIVERS:
        if key == "model":
            every = int(cfg["drive"]["perceive_every_n_steps"])
            _DRIVERS[key] = load_model_driver(OmegaConf.create(cfg), every)
        elif key in COMMAND_DRIVERS:
            _DRIVERS[key] = command_driver(key, cfg["drive"].get("clusters_file"))
        elif key == "expert":
            _DRIVERS[key] = ExpertDriver(VehicleConfig.from_config(cfg["drive"]["vehicle"]))
        else:
            _DRIVERS[key] = Reference(key)
    return _DRIVERS[key]


def _camera_view(
    cfg: Mapping[str, Any],
    world: DriveWorld,
    chapter: TestChapter,
    driver: Any,
    spec: CacheSpec | None,
) -> CameraView | None:
    """The driver's camera with the recording's lighting of the chapter (drawn as the
    recordings drew it: :func:`~semdrive.world.simulate.chapter_lighting`), or None."""
    if not driver.camera_keys:
        return None
    if spec is None:
        perception = Path(cfg["data"]["perception_dir"])
        raise FileNotFoundError(f"{perception / CACHE_FILE} not found: run the perception stage")
    world_cfg = cfg["world"]
    camera_cfg = world_cfg["sensors"]["camera"]
    rngs = RouteRandomness.for_route(int(world_cfg["seed"]), chapter.route_index)
    route = chapter.route_spec
    chapters = range(math.ceil(float(route["duration_s"]) / float(route["chapter_s"])))
    lighting = chapter_lighting(rngs.lighting, chapters, camera_cfg)
    segmentation = _segmentation(str(cfg["segmentation_checkpoint"]))
    return CameraView(
        world.camera, lighting.get(chapter.chapter, {}), rngs.render, keys=driver.camera_keys,
        segmentation=segmentation, spec=spec, jpeg_quality=int(camera_cfg["jpeg_quality"]),
        rate_hz=float(world_cfg["sensors"]["rate_hz"]),
        masks_from=getattr(driver, "masks_from", "network"),
    )  # fmt: skip


def read_cache_spec(perception_dir: Path | str) -> CacheSpec | None:
    """The perception cache's layout (``perception.json``), read once per stage in the main
    process and handed to every chapter; None where there is no cache."""
    path = Path(perception_dir) / CACHE_FILE
    if not path.is_file():
        return None
    info = json.loads(path.read_text())["spec"]
    return CacheSpec(
        image_size=tuple(info["image_size"]),
        feature_grid=tuple(info["feature_grid"]),
        mask_size=tuple(info["mask_size"]),
    )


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
    folder = DataLayout(cfg["paths"]["data_dir"]).annotated / chapter.route / "here"
    png = next(folder.rglob("*.png"), None)
    image = None if png is None else cv2.imread(str(png))
    if image is None:
        raise FileNotFoundError(f"no readable render under {folder}: run the features stage")
    return int(image.shape[0])


def _init_worker(torch_threads: int) -> None:
    """Once per worker process: logging and torch's threads."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_num_threads(torch_threads)


def drive_job(job: ChapterJob, attempt: int = 1) -> DriveLog:
    """Drive one chapter (in a worker process: libsumo runs one simulation per process);
    ``attempt`` is 2 for the retry after a worker died."""
    cfg, chapter = job.cfg, job.chapter
    started = time.perf_counter()
    world = _drive_world(cfg, chapter.map_name)
    driver = _driver(cfg)
    if isinstance(driver, ModelDriver):
        driver.reset()
    osm = world.osm_path
    source = MapSource(chapter.map_name, "prepared", osm, osm, world.net_path, job.scratch_dir)
    sim = Simulation(
        source, chapter.route_spec, cfg["world"], chapter.sumo_seed, SUMO_COLLISION_OPTIONS,
        net=world.traffic_net,
    )  # fmt: skip
    hook = FaultInjection.from_config(cfg["drive"].get("fault_injection")).hook(
        chapter.key, attempt
    )
    frames = None
    try:
        frames = run_to_start(sim, chapter)
        ready = time.perf_counter()
        drive = ChapterDrive(
            sim, chapter, driver, world, DriveSettings.from_config(cfg["drive"]),
            _camera_view(cfg, world, chapter, driver, job.cache_spec),
            _route_view(cfg, world, chapter, driver), job.video_frames,
        )  # fmt: skip
        result = drive.run(step_hook=hook)
    finally:
        if frames is not None:
            frames.close()
        sim.close()
    result.seconds["setup_s"] = ready - started
    log.info("%s %s: %s", driver_name_of(cfg), chapter.key, result.seconds)
    return result


def driver_name_of(cfg: Mapping[str, Any]) -> str:
    return str(cfg["experiment"]["name"]) if cfg["driver"] == "model" else str(cfg["driver"])


# ---- the stage ----------------------------------------------------------------------------


def _chapters(cfg: DictConfig) -> list[TestChapter]:
    """The test chapters to drive, each cut to ``drive.max_chapter_s`` where that is set."""
    data = DataLayout(cfg.paths.data_dir)
    splits = cfg.world.pipeline.splits
    spec = SplitSpec(tuple(splits.get("val") or ()), tuple(splits.get("test") or ()))
    nets = {name: data.world / f"{name}.net.xml" for name in cfg.world.maps}
    world = OmegaConf.to_container(cfg.world, resolve=True)
    chapters = read_test_chapters(data.recordings, world, spec, nets, tuple(cfg.drive.chapters))
    cap = cfg.drive.get("max_chapter_s")
    return [cut_chapter(c, cap) for c in chapters]


def _run_jobs(jobs: list[ChapterJob], workers: int, torch_threads: int) -> dict[str, Outcome]:
    """Every chapter through the crash-safe pool (one worker too: a dead libsumo then costs
    its chapter, not the stage)."""
    keys = [j.chapter.key for j in jobs]
    return run_isolated(
        drive_job, jobs, keys, max(1, min(workers, len(jobs))), initializer=_init_worker,
        initargs=(torch_threads,),
    )  # fmt: skip


def _outcome_record(outcome: Outcome) -> dict[str, Any]:
    return {"status": outcome.status, "attempts": outcome.attempts, "error": outcome.error}


def _write_outputs(
    tmp: Path,
    name: str,
    cfg: DictConfig,
    outcomes: Mapping[str, Outcome],
    chapters: list[TestChapter],
) -> dict[str, Any]:
    """The stage's files over the chapters driven (a failed chapter has no log: it is left
    out of the steps, events and scores, and only its outcome is recorded)."""
    driven = [c for c in chapters if outcomes[c.key].result is not None]
    logs: dict[str, DriveLog] = {c.key: outcomes[c.key].result for c in driven}
    steps = pd.DataFrame([row for c in driven for row in logs[c.key].steps])
    events = pd.DataFrame(
        [e for c in driven for e in logs[c.key].events],
        columns=["route", "chapter", "time_s", "x_m", "y_m", "kind", "detail"],
    )
    steps.to_parquet(tmp / "steps.parquet", index=False)
    events.to_parquet(tmp / "events.parquet", index=False)
    if driven:
        scores = total_metrics(steps, events, ScoreConfig.from_config(cfg.drive.score))
    else:
        scores = {"chapters": {}, "total": {}}
    for key, chapter_metrics in scores["chapters"].items():
        chapter_metrics.update(status=outcomes[key].status, attempts=outcomes[key].attempts)
    status = [outcomes[c.key].status for c in chapters]
    is_model = cfg.driver == "model"
    metrics = {
        "driver": name,
        "kind": "model"
        if is_model
        else "trivial"
        if cfg.driver in COMMAND_DRIVERS
        else "reference",
        "experiment": name if is_model else None,
        "seed": int(cfg.seed) if is_model else None,
        **scores,
        "outcomes": {c.key: _outcome_record(outcomes[c.key]) for c in chapters},
        "chapters_retried": status.count("retried"),
        "chapters_failed": status.count("failed"),
        "failed_chapters": [c.key for c in chapters if outcomes[c.key].status == "failed"],
        "max_chapter_s": cfg.drive.get("max_chapter_s"),
        "seconds": {c.key: logs[c.key].seconds for c in driven},
    }
    if cfg.drive.plots:
        (tmp / "plots").mkdir()
        for c in driven:
            rows = steps[(steps.route == c.route) & (steps.chapter == c.chapter)]
            hits = events[(events.route == c.route) & (events.chapter == c.chapter)]
            plot_chapter(rows, hits, tmp / "plots" / f"{c.route}_{c.chapter}.png",
                         f"{name}, {c.key}")  # fmt: skip
    video = logs[chapters[0].key].video if chapters[0].key in logs else []
    if video:
        fps = float(cfg.world.sensors.rate_hz) / int(cfg.drive.perceive_every_n_steps)
        with DriveVideo(tmp / "drive.mp4", fps=fps, max_frames=len(video)) as writer:
            for frame in video:
                writer.add(**frame)
    return metrics


def _mlflow_metrics(metrics: Mapping[str, Any]) -> dict[str, float]:
    """``drive/<metric>`` of the totals and the chapters lost, for the training's run."""
    values = {f"drive/{k}": float(v) for k, v in metrics["total"].items()
              if isinstance(v, int | float)}  # fmt: skip
    for key in ("chapters_retried", "chapters_failed"):
        values[f"drive/{key}"] = float(metrics[key])
    return values


def drive_stage(cfg: DictConfig) -> dict[str, Any]:
    """Drive every test chapter with the configured driver; write and return the metrics.
    Chapters whose worker died on every attempt are logged and left out of the scores; where
    none was driven the outputs are still written, then the stage raises."""
    # training's callbacks are not a drive's; with no experiment there is no checkpoint or run
    unused = (
        ("callbacks",) if cfg.driver == "model" else ("callbacks", "checkpoint_dir", "run_file")
    )
    with open_dict(cfg):
        for key in unused:
            if key in cfg.keys():  # noqa: SIM118 (`in cfg` would resolve it)
                del cfg[key]
    plain = OmegaConf.to_container(cfg, resolve=True)
    # a misspelt key: at once, not in every worker
    DriveSettings.from_config(plain["drive"])
    ScoreConfig.from_config(plain["drive"].get("score"))
    FaultInjection.from_config(plain["drive"].get("fault_injection"))
    name = driver_name(cfg)
    chapters = _chapters(cfg)
    if not chapters:
        raise ValueError(f"{cfg.paths.data_dir}: the world has no test chapters to drive")
    out_dir = Path(cfg.drive.out_root) / name
    spec = read_cache_spec(cfg.data.perception_dir) if cfg.driver == "model" else None
    with atomic_dir(out_dir) as tmp:
        scratch = tmp / ".sumo"
        video = int(cfg.drive.video_frames) if cfg.driver == "model" else 0
        jobs = [
            ChapterJob(c, plain, scratch / f"{c.route}_{c.chapter}", video if i == 0 else 0, spec)
            for i, c in enumerate(chapters)
        ]
        started = time.perf_counter()
        outcomes = _run_jobs(jobs, int(cfg.drive.workers), int(cfg.drive.torch_threads))
        metrics = _write_outputs(tmp, name, cfg, outcomes, chapters)
        metrics["wall_s"] = round(time.perf_counter() - started, 1)
        write_json(metrics, tmp / "metrics.json")
        shutil.rmtree(scratch, ignore_errors=True)
    failed = metrics["failed_chapters"]
    if failed:
        why = ", ".join(f"{k} ({metrics['outcomes'][k]['error']})" for k in failed)
        log.error(
            "%s: %d of %d chapters failed (their worker died on every attempt), left out of "
            "the scores: %s", name, len(failed), len(chapters), why,
        )  # fmt: skip
    if not metrics["total"]:
        raise RuntimeError(f"{name}: no chapter was driven (see {out_dir / 'metrics.json'})")
    if cfg.driver == "model":
        log_run_metrics(cfg, _mlflow_metrics(metrics), tags={})
    log.info("%s: %s", name, {k: metrics["total"][k] for k in
             ("route_completion_pct", "autonomy_pct", "driving_score")})  # fmt: skip
    return metrics
