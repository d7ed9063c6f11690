"""Seeding and deterministic kernels, so that a run is repeatable given its seed."""

from __future__ import annotations

import os

import torch
from lightning.pytorch import seed_everything


def make_deterministic(seed: int) -> int:
    """Seed Python, NumPy and torch (and DataLoader workers), and ask torch for
    deterministic kernels.

    ``warn_only=True``: the few operations without a deterministic implementation (some
    CUDA backward passes, e.g. of adaptive max-pooling) warn instead of failing the run.
    """
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS
    torch.backends.cudnn.benchmark = False
    torch.use_deterministic_algorithms(True, warn_only=True)
    return seed_everything(seed, workers=True, verbose=False)
