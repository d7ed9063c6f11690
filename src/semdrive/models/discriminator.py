"""Human-like module: a discriminator that tells human drivelets from model drivelets.

Imitation alone treats each future action as an independent regression target; the
discriminator judges the drivelet as a whole (how steering and speed evolve together over
three seconds), and the driving model learns to produce drivelets it cannot tell apart from
human ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

from torch import Tensor, nn

from semdrive.models.batch import HORIZON, SIGNALS
from semdrive.models.layers import MLP


class DriveletDiscriminator(nn.Module):
    """Drivelet (B, horizon, 2), normalised -> (B,) logit of "driven by a human".

    FC layers with leaky ReLU (the usual GAN choice: no dead units starve the generator of
    gradient) and a linear logit; the loss applies the sigmoid (``BCEWithLogits``). The
    default is the paper's 10-10-10; conf/model/discriminator/fc.yaml says why the
    embedded world's runs use a wider one.
    """

    def __init__(self, hidden: Sequence[int] = (10, 10, 10), horizon: int = HORIZON) -> None:
        super().__init__()
        self.horizon = horizon
        self.mlp = MLP(
            horizon * len(SIGNALS), hidden, out_dim=1, activation=partial(nn.LeakyReLU, 0.2)
        )

    def forward(self, drivelet: Tensor) -> Tensor:
        return self.mlp(drivelet.flatten(1)).squeeze(1)
