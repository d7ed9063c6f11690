"""Semantic map attention: which segmentation classes to promote in the current situation.

From the map features ``n_t`` (e.g. "traffic light in 30 m") and the LSTM's previous
hidden state ``h_{t-1}`` (what the model has seen so far), a fully connected network
predicts one weight per class. The paper normalises the weights by their L2 norm instead
of a softmax, because several classes may matter at once (pedestrians *and* the
crossing), whereas a softmax would make them compete.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semdrive.contracts import NUM_CLASSES
from semdrive.models.layers import MLP

#: The paper's epsilon: below this norm the vector is divided by epsilon instead.
PAPER_EPSILON = 1e-19


def promotion_vector(alpha: Tensor, eps: float = PAPER_EPSILON) -> Tensor:
    """``a = alpha / max(||alpha||_2, eps)`` over the last dimension.

    ``||a||_2 == 1`` whenever ``||alpha||_2 > eps``; a tinier alpha is scaled by ``1/eps``
    only, so that an all-zero alpha gives all-zero weights instead of NaN.
    """
    return F.normalize(alpha, p=2.0, dim=-1, eps=eps)


class MapAttention(nn.Module):
    """``a_t = normalise(f(n_t, h_{t-1}))`` with ``f`` = FC 128-64-num_classes.

    Args:
        feature_dim: width ``F`` of the semantic map vector ``n_t``.
        hidden_dim: LSTM hidden size of the front-camera module (64 in the paper).
        widths: hidden layers of ``f``; its output layer has ``num_classes`` units.
        num_classes: segmentation classes to weigh (19 for Cityscapes).
        eps: lower bound of the norm in the normalisation.
    """

    def __init__(
        self,
        feature_dim: int,
        hidden_dim: int = 64,
        widths: Sequence[int] = (128, 64),
        num_classes: int = NUM_CLASSES,
        eps: float = PAPER_EPSILON,
    ) -> None:
        super().__init__()
        self.feature_dim = feature_dim
        self.hidden_dim = hidden_dim
        self.num_classes = num_classes
        self.eps = eps
        self.mlp = MLP(feature_dim + hidden_dim, widths, out_dim=num_classes)

    def forward(self, map_features: Tensor, previous_hidden: Tensor) -> Tensor:
        """(B, F) ``n_t`` and (B, hidden_dim) ``h_{t-1}`` -> (B, num_classes) weights ``a_t``."""
        alpha = self.mlp(torch.cat([map_features, previous_hidden], dim=1))
        return promotion_vector(alpha, self.eps)

    @staticmethod
    def promote(weights: Tensor, masks: Tensor) -> Tensor:
        """``PCM_i = a_i * CM_i``: (B, C) weights times (B, C, H, W) masks."""
        return weights[:, :, None, None] * masks
