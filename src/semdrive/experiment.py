"""One experiment, as training and evaluation both see it: its config, its data, its model
and its MLflow run.

The neutral ground of ``semdrive.training`` and ``semdrive.evaluation``: neither reaches into
the other, both build an experiment here.

``conf/experiment/<name>.yaml`` (``# @package _global_``) composes the submodule configs
of ``conf/model/`` into ``cfg.model``: the LightningModule (:class:`ImitationModule` or
:class:`HumanLikeModule`) with the :class:`~semdrive.models.driving.DrivingModel` under
``cfg.model.net``. Sizes come from the ``size`` group (``conf/size/``), which the
experiments interpolate (``${size.camera_latent}`` ...) but do not choose.
"""

from __future__ import annotations

import copy
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from lightning.pytorch import LightningModule
from omegaconf import DictConfig, OmegaConf, open_dict

from semdrive.config import conf_dir
from semdrive.dataset.datamodule import ShardDataModule
from semdrive.io import write_json
from semdrive.models.batch import NormalisationStats
from semdrive.models.driving import DrivingModel
from semdrive.perception.cache import CACHE_FILE
from semdrive.training.reproducibility import make_deterministic

log = logging.getLogger(__name__)
#: The checkpoint with the lowest validation loss: the one evaluated, driven and reported.
BEST_CHECKPOINT = "best.ckpt"
#: The checkpoint of the last finished epoch: the one a killed run resumes from.
LAST_CHECKPOINT = "last.ckpt"
#: Beside the checkpoints: what the run was given and got (epochs, sequences, loss history).
TRAINING_SUMMARY = "training.json"


def available_experiments() -> list[str]:
    """Names accepted by ``+experiment=<name>``: the files in ``conf/experiment/``."""
    return sorted(path.stem for path in (conf_dir() / "experiment").glob("*.yaml"))


def check_experiment(name: str) -> None:
    """Raise a ``ValueError`` naming the available experiments if ``name`` is not one."""
    names = available_experiments()
    if name not in names:
        raise ValueError(f"unknown experiment {name!r}; available: {', '.join(names)}")


def compose_experiment(
    name: str, size: str = "embedded", overrides: Sequence[str] = ()
) -> DictConfig:
    """Compose one experiment at one size without a primary config (tests, benchmarks,
    notebooks); the training entry point composes its own ``train.yaml`` instead."""
    check_experiment(name)
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(overrides=[f"+experiment={name}", f"+size={size}", *overrides])


def build_lightning_module(
    cfg: DictConfig, stats: NormalisationStats | None = None
) -> LightningModule:
    """Instantiate ``cfg.model``; ``stats`` (the training split's) replace the config's."""
    return instantiate(_with_stats(cfg, stats).model)


def build_driving_model(cfg: DictConfig, stats: NormalisationStats | None = None) -> DrivingModel:
    """Instantiate only the driving model ``cfg.model.net`` (evaluation, export)."""
    return instantiate(_with_stats(cfg, stats).model.net)


def _with_stats(cfg: DictConfig, stats: NormalisationStats | None) -> DictConfig:
    # Update a copy of the whole tree: a detached sub-node would lose the absolute
    # interpolations (``${size.*}``, ``${model.net.feature_dim}``).
    if stats is None:
        return cfg
    cfg = copy.deepcopy(cfg)
    OmegaConf.update(cfg, "model.net.stats", asdict(stats), merge=True)
    return cfg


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


def prepare(cfg: DictConfig) -> tuple[DictConfig, ShardDataModule, LightningModule]:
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


def evaluated_checkpoint(checkpoint_dir: str | Path) -> Path:
    """The checkpoint of ``checkpoint_dir`` that evaluation and driving load: the best
    validation loss of the run (not the last epoch, which may be past it)."""
    path = Path(checkpoint_dir) / BEST_CHECKPOINT
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint {path}: train the experiment first")
    return path


def read_run_id(run_file: str | Path) -> str | None:
    """The MLflow run id a training wrote to its ``run_file``, or ``None``."""
    path = Path(run_file)
    return json.loads(path.read_text()).get("run_id") if path.is_file() else None


def update_run_file(run_file: str | Path, **fields: Any) -> None:
    """Merge ``fields`` into a run's ``run_file`` (atomically)."""
    path = Path(run_file)
    record = json.loads(path.read_text()) if path.is_file() else {}
    write_json({**record, **fields}, path)


def log_run_metrics(cfg: DictConfig, metrics: dict[str, float], tags: dict[str, str]) -> str | None:
    """Add ``metrics`` (and ``tags``) to the MLflow run the experiment's training wrote
    (evaluation, driving); ``None``, with a warning, where there is none."""
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    run_id = read_run_id(cfg.run_file)
    if run_id is None:
        log.warning("no MLflow run in %s: %d metrics not logged", cfg.run_file, len(metrics))
        return None
    client = MlflowClient(tracking_uri=cfg.mlflow.tracking_uri)
    now = int(time.time() * 1000)
    values = [Metric(k, float(v), now, 0) for k, v in metrics.items() if v == v]  # no NaN
    client.log_batch(run_id, metrics=values)
    for key, value in tags.items():
        client.set_tag(run_id, key, value)
    return run_id
