"""Training one experiment: shards -> Lightning -> checkpoints + an MLflow run.

The MLflow run gets the full resolved config as params and tags for the
experiment name and the paper's model id. Checkpoints go to
``checkpoint_dir`` (``last.ckpt`` after every epoch and at the end); with
``ckpt_path=last`` a killed run resumes from there, in the same MLflow run.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import EarlyStopping, LearningRateMonitor, ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger
from omegaconf import DictConfig, OmegaConf, open_dict

from semdrive.dataset.datamodule import ShardDataModule
from semdrive.io import write_json
from semdrive.models.batch import NormalisationStats
from semdrive.perception.cache import CACHE_FILE
from semdrive.training.experiments import available_experiments, build_lightning_module
from semdrive.training.reproducibility import make_deterministic

log = logging.getLogger(__name__)
RUN_ID_FILE = "mlflow_run_id.txt"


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


def datamodule_for(cfg: DictConfig) -> ShardDataModule:
    """The shards' DataModule (and the perception cache beside them); which inputs it
    decodes is the model's choice (:meth:`ShardDataModule.select_inputs`)."""
    size = cfg.size
    return ShardDataModule(
        cfg.data.shards_dir,
        batch_size=int(size.batch_size),
        num_workers=int(cfg.data.num_workers),
        shuffle_buffer=int(cfg.data.shuffle_buffer),
        train_batches_per_epoch=int(size.train_batches_per_epoch),
        camera_size=(int(size.image_width), int(size.image_height)),
        render_size=(int(size.map_size), int(size.map_size)),
        renders=(),
        camera=False,
        seed=int(cfg.seed),
        test_every_n_frames=int(cfg.data.get("test_every_n_frames", 1)),
        train_every_n_frames=int(cfg.data.get("train_every_n_frames", 1)),
        val_every_n_frames=int(cfg.data.get("val_every_n_frames", 1)),
        drop_feature_groups=tuple(int(g) for g in cfg.data.get("drop_feature_groups", ())),
        perception_dir=cfg.data.get("perception_dir"),
        samples_dir=cfg.data.get("samples_dir"),
    )


def _cache_shapes(perception_dir: str | None) -> dict[str, Any] | None:
    """The perception cache's array shapes, for the cached encoder's config."""
    if not perception_dir or not (Path(perception_dir) / CACHE_FILE).is_file():
        return None
    info = json.loads((Path(perception_dir) / CACHE_FILE).read_text())
    return {
        "feature_channels": int(info["feature_channels"]),
        "feature_grid": list(info["spec"]["feature_grid"]),
        "mask_size": list(info["spec"]["mask_size"]),
    }


def prepare(cfg: DictConfig) -> tuple[DictConfig, ShardDataModule, L.LightningModule]:
    """Check the experiment, read the shards' layout into the config, build data and model."""
    if "experiment" not in cfg:
        raise ValueError(
            "no experiment given: python src/train.py +experiment=<name>, with <name> one of "
            + ", ".join(available_experiments())
        )
    make_deterministic(int(cfg.seed))
    datamodule = datamodule_for(cfg)
    if datamodule.history != int(cfg.size.history):
        raise ValueError(
            f"the shards hold K={datamodule.history} frames per sample, size.history is "
            f"{cfg.size.history}: rebuild the shards or pick a matching size"
        )
    with open_dict(cfg):
        cfg.data.feature_dim = datamodule.feature_dim
        shapes = _cache_shapes(cfg.data.get("perception_dir"))
        if shapes is not None:
            cfg.data.perception = shapes
        by_experiment = cfg.size.get("epochs_by_experiment") or {}
        if cfg.experiment.name in by_experiment:  # cheap models train for more epochs
            cfg.trainer.max_epochs = int(by_experiment[cfg.experiment.name])
        masks = OmegaConf.select(cfg, "model.net.camera.masks")
        if masks is not None and "network" in masks:  # computed from the frames
            checkpoint = Path(cfg.segmentation_checkpoint)
            masks.network.checkpoint = str(checkpoint) if checkpoint.is_file() else None
            if not checkpoint.is_file():
                log.warning("no segmentation checkpoint at %s: random segmentation", checkpoint)
    stats = NormalisationStats.from_normalisation(datamodule.normalisation)
    module = build_lightning_module(cfg, stats)
    datamodule.select_inputs(module.net.inputs)
    return cfg, datamodule, module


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
        run_id=run_id_file.read_text().strip() if resume and run_id_file.is_file() else None,
        tags={
            "experiment": cfg.experiment.name,
            "paper_model_id": str(cfg.experiment.paper_model_id),
            "size": str(cfg.size.name),
            "world": str(cfg.world.name),
            "data_dir": str(cfg.data_dir),
            "seed": str(cfg.seed),  # the report's mean ± std runs over seeds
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
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    write_json(
        {"run_id": logger.run_id, "experiment": cfg.experiment.name, "metrics": metrics},
        checkpoint_dir / "train_summary.json",
    )
    log.info("trained %s: %s", cfg.experiment.name, json.dumps(metrics))
    return metrics
