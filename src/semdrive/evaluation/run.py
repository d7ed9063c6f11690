"""The ``clusters`` and ``evaluate`` stages.

``clusters`` fits the human drivelet clusters of H once, on the evaluation split.
``evaluate`` loads an experiment's evaluated checkpoint (``best.ckpt``), predicts the test
split (one frame in ``data.test_every_n_frames``), and writes ``<out_dir>/predictions.parquet`` and
``<out_dir>/metrics.json`` (a DVC metrics file: A_delta, A_v and sample counts on S, A, B,
C; H on S; the tolerance bands). The same metrics go to the experiment's MLflow run, the one
its training wrote (the run id in ``run_file``), as ``test/<subset>/<metric>``.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
from omegaconf import DictConfig

from semdrive.dataset.datamodule import ShardDataModule
from semdrive.errors import one_handler_per_record
from semdrive.evaluation.drivelets import DriveletClusters, drivelets
from semdrive.evaluation.metrics import evaluation_metrics, flat_metrics
from semdrive.evaluation.predict import prediction_table
from semdrive.experiment import (
    TRAINING_SUMMARY,
    evaluated_checkpoint,
    log_run_metrics,
    prepare,
    update_run_file,
)
from semdrive.io import atomic_dir, write_json

log = logging.getLogger(__name__)


def fit_clusters(cfg: DictConfig) -> dict[str, Any]:
    """Fit and store the k-means clusters of the human drivelets of ``cfg.split``."""
    data = ShardDataModule(
        cfg.shards_dir, batch_size=256, renders=(), camera=False,
        samples_dir=cfg.get("samples_dir"), test_every_n_frames=int(cfg.every_n_frames),
    )  # fmt: skip
    if cfg.split != "test":
        raise ValueError(f"clusters are fitted on the evaluation split 'test', not {cfg.split!r}")
    human = np.concatenate(
        [batch["target_raw"].numpy() for batch in data.test_dataloader()]
    ).astype(np.float64)
    norm = data.normalisation
    clusters = DriveletClusters.fit(
        human,
        mean=[norm["steering_deg"]["mean"], norm["speed_kmh"]["mean"]],
        std=[norm["steering_deg"]["std"], norm["speed_kmh"]["std"]],
        n_clusters=int(cfg.n_clusters),
        seed=int(cfg.seed),
        split=str(cfg.split),
        every_n_frames=int(cfg.every_n_frames),
    )
    clusters.save(cfg.out_file)
    log.info("fitted %d drivelet clusters on %d human windows", cfg.n_clusters, len(human))
    return clusters.info


def predict(
    cfg: DictConfig, module: L.LightningModule, datamodule: ShardDataModule, checkpoint: Path
) -> list[dict[str, Any]]:
    """``Trainer.predict`` of the checkpoint over the test split, on the training config's
    accelerator (a GPU where there is one) and one device: the table needs every batch in one
    process (a multi-GPU predict would split them across ranks)."""
    one_handler_per_record()
    trainer = L.Trainer(
        accelerator=str(cfg.trainer.accelerator),
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        deterministic=bool(cfg.trainer.get("deterministic", True)),
    )
    with warnings.catch_warnings():  # the loaders' workers are the config's choice
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        outputs = trainer.predict(module, datamodule=datamodule, ckpt_path=str(checkpoint))
    return list(outputs or [])


def evaluate(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Score one trained experiment on the test split; return the nested metrics."""
    checkpoint = evaluated_checkpoint(cfg.checkpoint_dir)
    cfg, datamodule, module = prepare(cfg)
    started = time.perf_counter()
    subsets = list(cfg.evaluation.subsets)
    table = prediction_table(predict(cfg, module, datamodule, checkpoint), subsets)
    seconds = time.perf_counter() - started
    clusters = DriveletClusters.load(cfg.evaluation.clusters)
    metrics = evaluation_metrics(
        table,
        clusters,
        radius_m=float(cfg.evaluation.tolerance_radius_m),
        tolerance_kmh=float(cfg.evaluation.tolerance_kmh),
        subsets=subsets,
    )
    if not np.isfinite(drivelets(table, "pred")).all():
        log.warning("%s predicted non-finite values", cfg.experiment.name)
    run_id = log_run_metrics(cfg, flat_metrics(metrics), {"evaluated_checkpoint": checkpoint.name})
    training = checkpoint.parent / TRAINING_SUMMARY
    with atomic_dir(cfg.evaluation.out_dir) as tmp:
        table.to_parquet(tmp / "predictions.parquet", index=False)
        write_json(metrics, tmp / "metrics.json")
        if training.is_file():  # the evaluated run's budget, beside its scores
            shutil.copyfile(training, tmp / TRAINING_SUMMARY)
    update_run_file(
        cfg.run_file,
        evaluation={
            "mlflow_run_id": run_id,
            "checkpoint": str(checkpoint),
            "out_dir": str(cfg.evaluation.out_dir),
            "test_every_n_frames": int(cfg.data.test_every_n_frames),
            "samples": len(table),
            "predict_seconds": round(seconds, 1),
            "samples_per_second": round(len(table) / max(seconds, 1e-9), 1),
        },
    )
    log.info("evaluated %s: %s", cfg.experiment.name, json.dumps(metrics.get("S", {})))
    return metrics
