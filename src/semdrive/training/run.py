"""Training one experiment: shards -> Lightning -> checkpoints + an MLflow run.

The MLflow run gets the full resolved config as params and tags for the
experiment name and the paper's model id. Checkpoints go to
``checkpoint_dir`` (``last.ckpt`` after every epoch and at the end); with
``ckpt_path=last`` a killed run resumes from there, in the same MLflow run.
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import EarlyStopping, LearningRateMonitor, ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger
from omegaconf import DictConfig, OmegaConf

from semdrive.errors import one_handler_per_record
from semdrive.experiment import RUN_ID_FILE, prepare, read_run_id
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


def training_callbacks(cfg: DictConfig, checkpoint_dir: Path) -> list[L.Callback]:
    """Checkpoints after every epoch (``last.ckpt`` for resuming), the learning rate into
    MLflow, and early stopping on ``val/loss`` when ``size.early_stopping_patience`` is set
    (its state is in the checkpoints, so a resumed run keeps counting)."""
    callbacks: list[L.Callback] = [
        ModelCheckpoint(
            dirpath=checkpoint_dir,
            filename="epoch{epoch:03d}",
            save_last=True,
            save_top_k=-1,
            auto_insert_metric_name=False,
        ),
        LearningRateMonitor(logging_interval="step"),
    ]
    patience = cfg.size.get("early_stopping_patience")
    if patience:
        callbacks.append(EarlyStopping(monitor="val/loss", mode="min", patience=int(patience)))
    return callbacks


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit one experiment; return the final logged metrics."""
    one_handler_per_record()
    cfg, datamodule, module = prepare(cfg)
    checkpoint_dir = Path(cfg.checkpoint_dir)
    checkpoint_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = cfg.ckpt_path
    run_id_file = checkpoint_dir / RUN_ID_FILE
    resume = ckpt_path == "last" and (checkpoint_dir / "last.ckpt").is_file()
    if ckpt_path == "last":
        ckpt_path = str(checkpoint_dir / "last.ckpt") if resume else None
    logger = MLFlowLogger(
        experiment_name=cfg.mlflow.experiment_name,
        tracking_uri=cfg.mlflow.tracking_uri,
        run_name=cfg.mlflow.get("run_name") or cfg.experiment.name,
        run_id=read_run_id(checkpoint_dir) if resume else None,
        tags={
            "experiment": cfg.experiment.name,
            "paper_model_id": str(cfg.experiment.paper_model_id),
            "size": str(cfg.size.name),
            "world": str(cfg.world.name),
            "data_dir": str(cfg.data_dir),
            "seed": str(cfg.seed),  # the report's mean ± std runs over seeds
            "model_parts": json.dumps(module.describe()),
            **{str(k): str(v) for k, v in (cfg.mlflow.get("tags") or {}).items()},
        },
    )
    if not resume:
        logger.log_hyperparams(_flat_params(cfg))
    run_id_file.write_text(logger.run_id + "\n")
    trainer = L.Trainer(
        **OmegaConf.to_container(cfg.trainer, resolve=True),
        logger=logger,
        callbacks=training_callbacks(cfg, checkpoint_dir),
        fast_dev_run=bool(cfg.fast_dev_run),
        default_root_dir=str(checkpoint_dir),
    )
    with warnings.catch_warnings():
        # The folder holds the run id written above (and, resuming, the checkpoints): expected.
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not")
        trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    write_json(
        {"run_id": logger.run_id, "experiment": cfg.experiment.name, "metrics": metrics},
        checkpoint_dir / "train_summary.json",
    )
    log.info("trained %s: %s", cfg.experiment.name, json.dumps(metrics))
    return metrics
