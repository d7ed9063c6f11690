"""The ``fit`` stage: train and evaluate every seed of one experiment, in one pool of processes.

One DVC stage per experiment (so editing ``conf/experiment/attention.yaml`` reruns attention
only), but not one process per seed and step: ``fit.workers`` processes (one per core by
default) each pay the imports once and take runs from a queue, a run being one seed's
training and then its evaluation. The torch threads of a process are the cores divided by
the runs in flight, so the last run of an odd count gets the cores the others left.

A run that raises ends the stage with its error (a bug or a user mistake); a worker that
dies (killed, out of memory) breaks the pool, and the stage ends with that error too: a
training has no safe partial result.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunJob:
    """One training + evaluation, as config overrides of ``conf/train.yaml`` and
    ``conf/evaluate.yaml`` (the same overrides compose both)."""

    name: str
    overrides: tuple[str, ...]
    evaluate_overrides: tuple[str, ...] = ()
    threads: int = 1
    evaluate: bool = True
    tags: dict[str, str] = field(default_factory=dict)


def threads_per_run(runs: int, workers: int, cores: int) -> list[int]:
    """Torch threads of each run, in queue order: the cores shared by the runs in flight
    when it starts (runs of about equal length finish about together)."""
    out = []
    for index in range(runs):
        in_flight = max(1, min(workers, runs - index))
        out.append(max(1, cores // in_flight))
    return out


def run_job(job: RunJob) -> dict[str, Any]:
    """Train, then evaluate, one run (in a worker process)."""
    import torch

    from semdrive.config import load_config
    from semdrive.evaluation.run import evaluate
    from semdrive.training.run import train

    torch.set_num_threads(job.threads)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    summary = train(load_config("train", list(job.overrides)))
    metrics = None
    if job.evaluate:
        overrides = [*job.overrides, *job.evaluate_overrides]
        metrics = evaluate(load_config("evaluate", overrides))
    return {"name": job.name, "training": summary, "metrics": metrics, "threads": job.threads}


def open_tracking(job: RunJob) -> None:
    """Create the job's MLflow store and experiment before the workers start: processes that
    open a new sqlite store at once race in its schema migration (alembic then fails)."""
    from mlflow.tracking import MlflowClient

    from semdrive.config import load_config

    cfg = load_config("train", list(job.overrides))
    client = MlflowClient(tracking_uri=cfg.logger.tracking_uri)
    if client.get_experiment_by_name(cfg.logger.experiment_name) is None:
        client.create_experiment(cfg.logger.experiment_name)


def run_jobs(jobs: Sequence[RunJob], workers: int) -> dict[str, dict[str, Any]]:
    """Run ``jobs`` on ``workers`` processes (in this process for one worker); results by
    job name, in the jobs' order."""
    if workers <= 1 or len(jobs) == 1:
        results = {job.name: run_job(job) for job in jobs}
    else:
        open_tracking(jobs[0])
        results = {}
        context = mp.get_context("spawn")  # no forked torch/libsumo state
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context) as pool:
            futures = {pool.submit(run_job, job): job.name for job in jobs}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                log.info("finished %s", futures[future])
    return {job.name: results[job.name] for job in jobs}


def with_threads(jobs: Sequence[RunJob], workers: int, cores: int | None = None) -> list[RunJob]:
    """The jobs with their torch threads set (:func:`threads_per_run`)."""
    cores = cores or len(os.sched_getaffinity(0))
    threads = threads_per_run(len(jobs), workers, cores)
    return [RunJob(j.name, j.overrides, j.evaluate_overrides, t, j.evaluate, j.tags)
            for j, t in zip(jobs, threads, strict=True)]  # fmt: skip


def fit_experiment(cfg: DictConfig) -> dict[str, dict[str, Any]]:
    """Train and evaluate ``cfg.seeds`` of ``cfg.experiment_name``; return each seed's training
    summary and test metrics."""
    seeds = [int(s) for s in cfg.seeds]
    if not seeds:
        raise ValueError("no seeds to fit: seeds=[0, 1, 2]")
    overrides = OmegaConf.to_container(cfg.overrides, resolve=False)  # resolved by train.yaml
    base = [f"+experiment={cfg.experiment_name}", f"world={cfg.world.name}", *map(str, overrides)]
    evaluate_only = tuple(map(str, OmegaConf.to_container(cfg.evaluate_overrides, resolve=False)))
    jobs = [RunJob(f"seed{s}", (*base, f"seed={s}"), evaluate_only) for s in seeds]
    workers = int(cfg.workers)
    results = run_jobs(with_threads(jobs, workers), workers)
    for name, result in results.items():
        training = result["training"]
        log.info(
            "%s %s: %d epochs (best %s), %d sequences, %.0f s; test S A_delta %.4g, A_v %.4g",
            cfg.experiment_name, name, training["epochs"], training["best_epoch"],
            training["sequences"], training["train_wall_s"],
            result["metrics"]["S"]["A_delta_deg2"], result["metrics"]["S"]["A_v_kmh2"],
        )  # fmt: skip
    return results
