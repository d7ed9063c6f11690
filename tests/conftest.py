"""Shared fixtures: the tiny embedded world, simulated once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from semdrive.config import load_config, to_dict


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``semdrive simulate world=tiny`` into a temporary folder; returns its out_dir."""
    from semdrive.world.simulate import simulate_world

    out_dir = tmp_path_factory.mktemp("tiny")
    cfg = load_config("simulate", ["world=tiny"])
    cwd = os.getcwd()
    os.chdir(out_dir.parent)  # a relative out_dir, as `dvc repro` passes it
    try:
        simulate_world(to_dict(cfg.world), Path(out_dir.name), workers=2)
    finally:
        os.chdir(cwd)
    return out_dir
