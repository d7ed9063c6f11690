"""Learning-rate schedule of every driving model: linear warm-up, then cosine decay.

Adam at a fixed rate for a few hundred steps (the first embedded budget) leaves the models
near their initial weights; a short warm-up lets a higher peak rate be used safely, and the
cosine decay to ``min_factor`` of it settles the weights before early stopping or the cap
ends the run. The length is the trainer's planned number of optimiser steps
(``Trainer.estimated_stepping_batches``), so the schedule follows ``size``'s caps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class WarmupCosine:
    """``warmup_fraction`` of the steps rise linearly to the optimiser's rate; the rest fall
    along a half cosine to ``min_factor`` of it."""

    warmup_fraction: float = 0.05
    min_factor: float = 0.05

    def factor(self, step: int, total_steps: int) -> float:
        total = max(int(total_steps), 1)
        warmup = max(round(self.warmup_fraction * total), 1)
        if step < warmup:
            return (step + 1) / warmup
        progress = min((step - warmup) / max(total - warmup, 1), 1.0)
        return self.min_factor + (1.0 - self.min_factor) * 0.5 * (
            1.0 + math.cos(math.pi * progress)
        )

    def scheduler(
        self, optimizer: torch.optim.Optimizer, total_steps: int
    ) -> torch.optim.lr_scheduler.LambdaLR:
        return torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda step: self.factor(step, total_steps)
        )
