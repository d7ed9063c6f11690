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
from omegaconf import DictConfig, OmegaConf

from semdrive.config import conf_dir
from semdrive.dataset.datamodule import ShardDataModule
from semdrive.io import write_json
from semdrive.models.batch import NormalisationStats
from semdrive.models.driving import DrivingModel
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


def prepare(cfg: DictConfig) -> tuple[DictConfig, ShardDataModule, LightningModule]:
    """Check the experiment, build its data (``cfg.data``) and model (``cfg.model``).

    The config is read, not rewritten: the model's widths that depend on the data (the
    semantic vector's width, the perception cache's shapes) come from read-only resolvers
    over the stage outputs (``semdrive.config``), so the config logged is the one trained."""
    if "experiment" not in cfg:
        raise ValueError(
            "no experiment given: python src/train.py +experiment=<name>, with <name> one of "
            + ", ".join(available_experiments())
        )
    make_deterministic(int(cfg.seed))
    # the inputs decoded are the model's choice (select_inputs), not the config's
    datamodule: ShardDataModule = instantiate(cfg.data, renders=(), camera=False, _convert_="all")
    if datamodule.history != int(cfg.size.history):
        raise ValueError(
            f"the shards hold K={datamodule.history} frames per sample, size.history is "
            f"{cfg.size.history}: rebuild the shards or pick a matching size"
        )
    stats = NormalisationStats.from_normalisation(datamodule.normalisation)
    module = build_lightning_module(cfg, stats)
    module.model_record = model_record(cfg, stats, datamodule)
    datamodule.select_inputs(module.net.inputs)
    return cfg, datamodule, module


def model_record(
    cfg: DictConfig, stats: NormalisationStats, datamodule: ShardDataModule
) -> dict[str, Any]:
    """The resolved ``cfg.model`` (the training split's normalisation in it) and the data
    contract of its inputs: saved in every checkpoint (``ImitationModule.on_save_checkpoint``)
    for :func:`load_trained_module`."""
    return {
        "experiment": str(cfg.experiment.name),
        "model": OmegaConf.to_container(_with_stats(cfg, stats).model, resolve=True),
        "data": {
            "history": int(datamodule.history),
            "stride": int(datamodule.stats.stride),
            "masks_from": str(datamodule.masks_from),
        },
    }


def load_trained_module(checkpoint: str | Path) -> tuple[LightningModule, dict[str, Any]]:
    """A trained module from its checkpoint alone (no config, no training data), and the
    checkpoint's data contract (``history``, ``stride``, ``masks_from``). Driving and export
    load this way."""
    import torch

    from semdrive.contracts import MODEL_RECORD_KEY

    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    record = saved.get(MODEL_RECORD_KEY)
    if record is None:
        raise ValueError(f"{checkpoint}: no {MODEL_RECORD_KEY!r} entry (not a semdrive training)")
    module = instantiate(OmegaConf.create(record["model"]))
    module.load_state_dict(saved["state_dict"])
    module.model_record = record
    return module.eval(), dict(record["data"])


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
    client = MlflowClient(tracking_uri=cfg.logger.tracking_uri)
    now = int(time.time() * 1000)
    values = [Metric(k, float(v), now, 0) for k, v in metrics.items() if v == v]  # no NaN
    client.log_batch(run_id, metrics=values)
    for key, value in tags.items():
        client.set_tag(run_id, key, value)
    return run_id
