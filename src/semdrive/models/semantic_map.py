"""Semantic map module: a small fully connected network on the map vector ``n_t``.

This is the paper's "late fusion": the encoded map features of the current step only (the
authors found no gain from a sequence of ``n_t`` or a recurrent network) go through three
layers of 30 units, and the result ``z_n`` joins the other latents before the control heads.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

from semdrive.models.layers import MLP


class SemanticMapEncoder(nn.Module):
    """``n_t`` (B, F) -> ``z_n`` (B, hidden[-1]) through FC layers with ReLU (30-30-30)."""

    def __init__(self, feature_dim: int, hidden: Sequence[int] = (30, 30, 30)) -> None:
        super().__init__()
        self.feature_dim = feature_dim
        self.mlp = MLP(feature_dim, hidden)
        self.out_dim = self.mlp.out_dim

    def forward(self, map_features: Tensor) -> Tensor:
        return self.mlp(map_features)
