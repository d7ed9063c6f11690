"""Training one experiment: shards -> Lightning -> checkpoints + an MLflow run.

The MLflow run gets the full resolved config as params and tags for the
experiment name and the paper's model id. ``checkpoint_dir`` holds two checkpoints:
``best.ckpt`` (the lowest ``val/loss``: the one evaluated, driven and reported) and
``last.ckpt`` (after every epoch); with ``ckpt_path=last`` a killed run resumes from there,
in the same MLflow run. The run's id, dates and times go to ``run_file``, apart from the
checkpoints, so an unchanged run's outputs hash the same.
"""

from __future__ import annotations

import datetime
import json
import logging
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger
from omegaconf import DictConfig, OmegaConf

from semdrive.errors import one_handler_per_record
from semdrive.experiment import (
    BEST_CHECKPOINT,
    LAST_CHECKPOINT,
    TRAINING_SUMMARY,
    prepare,
    read_run_id,
    update_run_file,
)
from semdrive.io import write_json

log = logging.getLogger(__name__)


def _flat_params(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config as flat ``a.b.c`` MLflow params (values cut to MLflow's limit)."""
    flat: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        else:
            flat[prefix[:-1]] = str(node)[:6000]

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    # of the world, what training reads: its name and pipeline sizes (not the simulation's)
    return {
        k: v
        for k, v in flat.items()
        if not k.startswith("world.") or k == "world.name" or k.startswith("world.pipeline.")
    }


class EpochHistory(L.Callback):
    """The epoch means of the training and validation loss (and a GAN's held-out discriminator
    accuracy), for the report's learning curves (read from the stage's files, not MLflow)."""

    def __init__(self) -> None:
        self.epochs: list[dict[str, float]] = []

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        metrics = trainer.callback_metrics
        row = {"epoch": int(trainer.current_epoch), "sequences": sequences_seen(trainer)}
        for key, name in (
            ("train/loss_epoch", "train_loss"), ("val/loss", "val_loss"),
            ("val/d_accuracy", "val_d_accuracy"),
        ):  # fmt: skip
            if key in metrics:
                row[name] = float(metrics[key])
        self.epochs.append(row)

    def state_dict(self) -> dict[str, Any]:
        return {"epochs": self.epochs}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.epochs = list(state_dict.get("epochs", []))


def sequences_seen(trainer: L.Trainer) -> int:
    """Training sequences the run has seen so far, over all devices (counted in finished
    batches, not optimiser steps: the GAN steps two optimisers per batch)."""
    batch = int(trainer.datamodule.batch_size) if trainer.datamodule is not None else 1
    batches = trainer.fit_loop.epoch_loop.batch_progress.total.completed
    return int(batches) * batch * int(trainer.world_size)


def training_callbacks(cfg: DictConfig) -> list[L.Callback]:
    """The callbacks of ``cfg.callbacks`` (conf/callbacks/), each built with ``instantiate``;
    a null entry is left out. Their state is in the checkpoints, so a resumed run keeps it."""
    nodes = cfg.get("callbacks") or {}
    return [instantiate(node) for node in nodes.values() if node is not None]


def train(cfg: DictConfig) -> dict[str, Any]:
    """Fit one experiment; return its budget and loss history (:func:`training_summary`)."""
    one_handler_per_record()
    started = time.perf_counter()
    cfg, datamodule, module = prepare(cfg)
    checkpoint_dir = Path(cfg.checkpoint_dir)
    checkpoint_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = cfg.ckpt_path
    run_file = Path(cfg.run_file)
    resume = ckpt_path == "last" and (checkpoint_dir / LAST_CHECKPOINT).is_file()
    if ckpt_path == "last":
        ckpt_path = str(checkpoint_dir / LAST_CHECKPOINT) if resume else None
    elif ckpt_path is None:  # a fresh run: no checkpoint of an earlier one is left to mix in
        for name in (BEST_CHECKPOINT, LAST_CHECKPOINT):
            (checkpoint_dir / name).unlink(missing_ok=True)
    logger: MLFlowLogger = instantiate(
        cfg.logger,
        run_id=read_run_id(run_file) if resume else None,
        tags={
            "experiment": cfg.experiment.name,
            "paper_model_id": str(cfg.experiment.paper_model_id),
            "size": str(cfg.size.name),
            "world": str(cfg.world.name),
            "seed": str(cfg.seed),  # the report's mean ± std runs over seeds
            "model_parts": json.dumps(module.describe()),
            **{str(k): str(v) for k, v in (cfg.logger.get("tags") or {}).items()},
        },
    )
    if not resume:
        logger.log_hyperparams(_flat_params(cfg))
    update_run_file(run_file, run_id=logger.run_id, experiment=cfg.experiment.name,
                    seed=int(cfg.seed), started=_now())  # fmt: skip
    callbacks = training_callbacks(cfg)
    clip = {  # the same norm for every model; manual optimisation (the GAN) clips itself
        "gradient_clip_val": module.gradient_clip_val if module.automatic_optimization else None
    }
    trainer = L.Trainer(
        **OmegaConf.to_container(cfg.trainer, resolve=True),
        **clip,
        logger=logger,
        callbacks=callbacks,
        fast_dev_run=bool(cfg.fast_dev_run),
        default_root_dir=str(checkpoint_dir),
    )
    with warnings.catch_warnings():
        # The folder holds the run id written above (and, resuming, the checkpoints): expected.
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not")
        trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    summary = {
        "experiment": cfg.experiment.name,
        "paper_model_id": str(cfg.experiment.paper_model_id),
        "seed": int(cfg.seed),
        "model_parts": module.describe(),
        **training_summary(trainer, callbacks),
    }
    write_json(summary, checkpoint_dir / TRAINING_SUMMARY)
    wall_s = round(time.perf_counter() - started, 1)
    update_run_file(run_file, finished=_now(), train_wall_s=wall_s, resumed=bool(resume))
    log.info("trained %s seed %s in %.0f s: %s", cfg.experiment.name, cfg.seed, wall_s,
             json.dumps({k: v for k, v in summary.items() if k != "history"}))  # fmt: skip
    return {**summary, "train_wall_s": wall_s}


def training_summary(trainer: L.Trainer, callbacks: list[L.Callback]) -> dict[str, Any]:
    """What a run was given and got (deterministic for a seeded run): epochs, sequences, the
    best epoch and its validation loss, the cap, the loss history."""
    best = next((c for c in callbacks if isinstance(c, ModelCheckpoint)), None)
    recorder = next((c for c in callbacks if isinstance(c, EpochHistory)), None)
    history = recorder.epochs if recorder is not None else []
    val = [row.get("val_loss", float("inf")) for row in history]
    best_epoch = int(history[int(np.argmin(val))]["epoch"]) if history else None
    score = best.best_model_score if best is not None else None
    epochs = int(trainer.current_epoch)  # finished epochs, a resumed run's included
    return {
        "epochs": epochs,
        "max_epochs": int(trainer.max_epochs or 0),
        "sequences": sequences_seen(trainer),
        "best_epoch": best_epoch,
        "best_val_loss": None if score is None else float(score),
        "stopped_early": bool(trainer.should_stop and epochs < (trainer.max_epochs or 0)),
        "history": history,
    }


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
