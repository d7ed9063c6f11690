"""Hydra configuration: one ``conf/`` tree for the CLI stages, training and evaluation.

The stages compose their config with Hydra's compose API, so ``semdrive
simulate world=tiny`` takes the same overrides as ``python src/train.py``.
No ``${hydra:...}`` interpolation is used: paths stay plain and DVC can track them.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

from semdrive import contracts


def size_tag(size: str, world: str) -> str:
    """``""`` for a world's own training size, else ``-<size>``: a run at another size (e.g.
    ``size=paper`` on the embedded world) gets its own checkpoint and evaluation folders."""
    return "" if str(size) == str(world) else f"-{size}"


def pipeline_param(key: str, params_file: str = "params.yaml") -> object:
    """A value of the pipeline's ``params.yaml`` (in the working directory, the repository's
    root where DVC runs the stages): the one definition of the seeds the stages share."""
    path = Path(params_file)
    if not path.is_file():
        raise FileNotFoundError(
            f"no {path.resolve()}: run from the repository's root or set {key}="
        )
    params = OmegaConf.load(path)
    if key not in params:
        raise ValueError(f"{path} has no {key!r}")
    return OmegaConf.to_container(params, resolve=True)[key]


def perception_spec(key: str, perception_dir: str | None, default: object = None) -> object:
    """:func:`semdrive.contracts.perception_spec` with lists as config nodes (so that
    ``OmegaConf.resolve`` can store them)."""
    value = contracts.perception_spec(key, perception_dir, default)
    return OmegaConf.create(value) if isinstance(value, list | dict) else value


for _name, _resolver in (
    ("contract", contracts.resolve), ("size_tag", size_tag), ("params", pipeline_param),
    ("shards_feature_dim", contracts.shards_feature_dim),
    ("perception_spec", perception_spec),
):  # fmt: skip
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _resolver)


def known_values(
    schema: type, cfg: Mapping[str, Any] | None, where: str, *, also: Iterable[str] = ()
) -> dict[str, Any]:
    """The entries of config section ``cfg`` (None: empty) that are fields of the dataclass
    ``schema``. Every section read into a dataclass goes through here, so a misspelt key is
    refused everywhere alike: a key that is neither a field nor one of ``also`` (keys of the
    same section that other code reads) is a ``ValueError`` naming it, not a silent default."""
    values = dict(cfg or {})
    names = {f.name for f in dataclasses.fields(schema)}
    unknown = sorted(set(values) - names - set(also))
    if unknown:
        known = ", ".join(sorted(names | set(also)))
        raise ValueError(f"{where}: unknown key {unknown[0]!r} (known: {known})")
    return {k: v for k, v in values.items() if k in names}


def conf_dir() -> Path:
    """The ``conf/`` folder: ``$SEMDRIVE_CONF_DIR`` or the repository's own."""
    env = os.environ.get("SEMDRIVE_CONF_DIR")
    path = Path(env) if env else Path(__file__).resolve().parents[2] / "conf"
    if not path.is_dir():
        raise FileNotFoundError(
            f"config folder {path} not found; set SEMDRIVE_CONF_DIR to the repository's conf/"
        )
    return path


def load_config(name: str, overrides: Sequence[str] = (), *, resolve: bool = True) -> DictConfig:
    """Compose ``conf/<name>.yaml`` with command-line style overrides (and resolve it)."""
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name=name, overrides=list(overrides))
    if resolve:
        OmegaConf.resolve(cfg)
    return cfg


def to_dict(cfg: DictConfig) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
