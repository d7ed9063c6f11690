"""The experiments of the paper's Table II as Hydra configs, and building them.

``conf/experiment/<name>.yaml`` (``# @package _global_``) composes the submodule configs
of ``conf/model/`` into ``cfg.model``: the LightningModule (:class:`ImitationModule` or
:class:`HumanLikeModule`) with the :class:`~semdrive.models.driving.DrivingModel` under
``cfg.model.net``. Sizes come from the ``size`` group (``conf/size/``), which the
experiments interpolate (``${size.camera_latent}`` ...) but do not choose.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import asdict

from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from lightning.pytorch import LightningModule
from omegaconf import DictConfig, OmegaConf

from semdrive.config import conf_dir
from semdrive.models.batch import NormalisationStats
from semdrive.models.driving import DrivingModel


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
