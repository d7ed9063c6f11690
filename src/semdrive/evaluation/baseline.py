"""Non-neural reference rows for Table II: gradient boosting on the semantic map vector.

Next to the constant training mean (the floor), a row a network should at least match: a
scikit-learn ``HistGradientBoostingRegressor`` per predicted value (steering and speed at
t+1, t+2, t+3 s) on the K steps of the semantic map vector n_t of each training sample, the
input of the paper's semantic map branch and nothing else (no camera, no render, no CAN).
With ``last_step_only`` it reads n_t at t alone (``gbm_semantic_t``), as the networks'
semantic branch does: the K steps of smoothed matched positions also carry speed. With
``can_speed`` the CAN speed at t is added (``gbm_semantic_can``): an upper reference that
sees an input no network has (a camera model has to infer it from its K frames of motion).
Each row is fitted on the training split, scored on the test split exactly as the networks are
(:func:`semdrive.evaluation.metrics.evaluation_metrics` on the same prediction table), and
logged to MLflow as one more experiment (``tags.experiment``), so ``semdrive report`` lists
it like any model.
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

import mlflow
import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf
from sklearn.ensemble import HistGradientBoostingRegressor

from semdrive.dataset.datamodule import ShardDataModule
from semdrive.evaluation.drivelets import DriveletClusters
from semdrive.evaluation.metrics import evaluation_metrics, flat_metrics
from semdrive.evaluation.predict import prediction_columns, sorted_table
from semdrive.io import atomic_dir, write_json

log = logging.getLogger(__name__)
#: Table II's part columns of this row (the report reads them from the run's tag).
MODEL_PARTS = {"semantic_map": True}  # the report's part columns (ImitationModule.describe)


def _samples(
    batches: Any, limit: int | None = None, can_speed: bool = False, last_step_only: bool = False
) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """(inputs (N, K*F [+ 1]), human drivelets (N, 3, 2) in real units, metas) of a loader;
    with ``last_step_only`` the inputs are n_t at t alone (N, F [+ 1]); with ``can_speed``
    the last input column is the CAN speed (km/h) at t."""
    features, targets, metas = [], [], []
    n = 0
    for batch in batches:
        steps = batch["features"][:, -1:] if last_step_only else batch["features"]  # t is last
        x = steps.reshape(len(steps), -1).numpy()
        if can_speed:  # the shards' meta carries the CAN values at t ("current")
            speed = np.asarray([m["current"][1] for m in batch["meta"]], dtype=x.dtype)
            x = np.column_stack([x, speed])
        features.append(x)
        targets.append(batch["target_raw"].numpy())
        metas.extend(batch["meta"])
        n += len(batch["meta"])
        if limit is not None and n >= limit:
            break
    if not features:
        raise ValueError("no samples: the split is empty")
    x, y = np.concatenate(features), np.concatenate(targets).astype(np.float64)
    return (x[:limit], y[:limit], metas[:limit]) if limit is not None else (x, y, metas)


class GradientBoostingDriver:
    """One gradient-boosting regressor per (horizon, signal) of the drivelet."""

    def __init__(self, **gbm: Any) -> None:
        self.gbm = dict(gbm)
        self.models: list[HistGradientBoostingRegressor] = []
        self.shape: tuple[int, ...] = ()

    def fit(self, x: np.ndarray, drivelets: np.ndarray) -> GradientBoostingDriver:
        flat = drivelets.reshape(len(drivelets), -1)
        self.models = [
            HistGradientBoostingRegressor(**self.gbm).fit(x, flat[:, j])
            for j in range(flat.shape[1])
        ]
        self.shape = drivelets.shape[1:]
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        if not self.models:
            raise RuntimeError("fit the baseline first")
        return np.stack([m.predict(x) for m in self.models], axis=1).reshape(-1, *self.shape)


def inputs_text(can_speed: bool, last_step_only: bool) -> str:
    """What a baseline row reads, for Table II's "Paper id" cell (the paper has no such row)."""
    text = "n_t at t only" if last_step_only else "n_t, K steps"
    if can_speed:
        text += ", + the current CAN speed: an input no network has"
    return f"- ({text})"


def run_baseline(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Fit on the training split, score the test split, write and log the metrics."""
    started = time.perf_counter()
    train = ShardDataModule(
        cfg.shards_dir,
        batch_size=256,
        renders=(),
        camera=False,
        samples_dir=cfg.get("samples_dir"),
        train_every_n_frames=int(cfg.train_every_n_frames),
    )
    every = int(cfg.train_every_n_frames)
    can, last = bool(cfg.can_speed), bool(cfg.last_step_only)
    x, y, _ = _samples(
        train.split_dataloader("train", every), cfg.get("max_train_samples"), can, last
    )
    gbm = OmegaConf.to_container(cfg.gbm, resolve=True)
    driver = GradientBoostingDriver(**gbm).fit(x, y)
    fitted = time.perf_counter()
    test = ShardDataModule(
        cfg.shards_dir, batch_size=256, renders=(), camera=False,
        samples_dir=cfg.get("samples_dir"), test_every_n_frames=int(cfg.test_every_n_frames),
    )  # fmt: skip
    x_test, human, metas = _samples(test.test_dataloader(), can_speed=can, last_step_only=last)
    subsets = list(cfg.evaluation.subsets)
    table = sorted_table(
        [pd.DataFrame(prediction_columns(metas, human, driver.predict(x_test), subsets))]
    )
    metrics = evaluation_metrics(
        table,
        DriveletClusters.load(cfg.evaluation.clusters),
        radius_m=float(cfg.evaluation.tolerance_radius_m),
        tolerance_kmh=float(cfg.evaluation.tolerance_kmh),
        subsets=subsets,
    )
    mlflow.set_tracking_uri(cfg.logger.tracking_uri)
    mlflow.set_experiment(cfg.logger.experiment_name)
    tags = {
        "experiment": str(cfg.name),
        "paper_model_id": inputs_text(can, last),
        "size": str(cfg.training_size),
        "world": str(cfg.world.name),
        "data_dir": str(cfg.paths.data_dir),
        "seed": str(gbm.get("random_state", 0)),
        "model_parts": json.dumps(MODEL_PARTS, ensure_ascii=False),
        "evaluated_on": str(cfg.shards_dir),
    }
    with mlflow.start_run(run_name=str(cfg.name), tags=tags) as run:
        mlflow.log_params({f"gbm.{k}": v for k, v in gbm.items()})
        mlflow.log_params({"train_samples": len(x), "feature_width": x.shape[1],
                           "can_speed": can, "last_step_only": last})  # fmt: skip
        mlflow.log_metrics(flat_metrics(metrics))
        run_id = run.info.run_id
    with atomic_dir(cfg.out_dir) as tmp:
        table.to_parquet(tmp / "predictions.parquet", index=False)
        write_json(metrics, tmp / "metrics.json")
        write_json(  # what the report's row shows of the model (as a network's training.json)
            {"experiment": str(cfg.name), "paper_model_id": inputs_text(can, last),
             "model_parts": MODEL_PARTS,
             "seed": int(gbm.get("random_state", 0)), "train_samples": len(x)},
            tmp / "training.json",
        )  # fmt: skip
    write_json(
        {
            "experiment": str(cfg.name),
            "mlflow_run_id": run_id,
            "train_samples": len(x),
            "test_samples": len(table),
            "fit_seconds": round(fitted - started, 1),
            "config": OmegaConf.to_container(cfg, resolve=True),
        },
        cfg.run_file,
    )
    log.info("baseline %s: %s", cfg.name, json.dumps(metrics.get("S", {})))
    return metrics
