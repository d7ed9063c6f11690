"""Control module: two action heads, one for the steering-wheel angle, one for speed.

Steering and speed depend on different cues (road geometry versus traffic and rules), so
each gets its own head, as in Hecker et al. 2018. Each head is FC 64-64-32 and a linear
output of ``1 + horizon`` values: its signal now (t, the command that drives in closed loop)
and at t+1, t+2, t+3 s (the drivelet, the paper's outputs).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from semdrive.models.batch import HORIZON
from semdrive.models.layers import MLP


class ControlHeads(nn.Module):
    """Concatenated latents (B, in_dim) -> (B, 1 + horizon, 2) of (steering, speed): the
    command at t, then the drivelet.

    The output is in the normalised units of the targets (see :mod:`semdrive.models.batch`).
    """

    def __init__(
        self, in_dim: int, hidden: Sequence[int] = (64, 64, 32), horizon: int = HORIZON
    ) -> None:
        super().__init__()
        self.horizon = horizon
        self.steering = MLP(in_dim, hidden, out_dim=1 + horizon)
        self.speed = MLP(in_dim, hidden, out_dim=1 + horizon)

    def forward(self, latents: Tensor) -> Tensor:
        return torch.stack([self.steering(latents), self.speed(latents)], dim=-1)
