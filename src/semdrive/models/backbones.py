"""The per-frame image encoder of the front-camera module: a ResNet18.

The paper feeds every camera frame through a ResNet18 and gives the resulting latent
``z_I`` to an LSTM. With segmentation masks the same network reads a 22-channel "image"
(RGB + 19 masks) and only its first convolution is widened.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn
from torchvision.models.resnet import BasicBlock, ResNet

from semdrive.models.layers import ImageNetNormalise, load_backbone_weights, load_state_dict_file

RESNET18_FEATURES = 512


def widen_input_weight(weight: Tensor, in_channels: int) -> Tensor:
    """Pad a first-convolution kernel (out, 3, kh, kw) with zeros to ``in_channels`` inputs.

    Zero filters for the extra channels make the widened network compute exactly what the
    pretrained RGB network computes until training teaches it to use the masks; the zero
    weights still receive gradients, so nothing stays dead.
    """
    out_channels, rgb, kh, kw = weight.shape
    if in_channels < rgb:
        raise ValueError(f"cannot narrow a {rgb}-channel kernel to {in_channels} channels")
    wide = weight.new_zeros(out_channels, in_channels, kh, kw)
    wide[:, :rgb] = weight
    return wide


class ResNet18Encoder(ResNet):
    """ResNet18 trunk, global average pool, optional linear projection to ``latent_dim``.

    Input: RGB in [0, 1], optionally followed by mask channels; the RGB channels are scaled
    with the ImageNet statistics inside, so the encoder can also be trained alone.

    Subclasses torchvision's ResNet so that the parameter names are torchvision's and an
    ImageNet ``resnet18`` state dict loads directly.

    Args:
        in_channels: 3 for RGB, 22 for RGB + 19 segmentation confidence masks.
        latent_dim: width of ``z_I``; ``None`` keeps the 512 pooled ResNet features.
        weights_path: local state dict (torchvision ImageNet ``resnet18`` or a checkpoint of
            this class); ``None`` = random init. Never downloads.
    """

    def __init__(
        self,
        in_channels: int = 3,
        latent_dim: int | None = None,
        weights_path: str | Path | None = None,
    ) -> None:
        super().__init__(BasicBlock, [2, 2, 2, 2])
        self.fc = nn.Identity()  # the ImageNet classifier is not part of the encoder
        self.normalise = ImageNetNormalise()
        self.in_channels = in_channels
        if in_channels != 3:
            old = self.conv1
            self.conv1 = nn.Conv2d(
                in_channels, old.out_channels, old.kernel_size, old.stride, old.padding, bias=False
            )
            nn.init.kaiming_normal_(self.conv1.weight, mode="fan_out", nonlinearity="relu")
        if latent_dim is None:
            self.project: nn.Module = nn.Identity()
            self.out_dim = RESNET18_FEATURES
        else:
            self.project = nn.Sequential(nn.Linear(RESNET18_FEATURES, latent_dim), nn.ReLU())
            self.out_dim = latent_dim
        if weights_path is not None:
            self.load_weights(weights_path)

    def load_weights(self, path: str | Path) -> None:
        """Load ImageNet (or own) weights; a 3-channel first kernel is zero-padded if needed."""
        state = load_state_dict_file(path)
        first = state.get("conv1.weight")
        if first is not None and first.shape[1] != self.in_channels:
            state["conv1.weight"] = widen_input_weight(first, self.in_channels)
        with torch.no_grad():
            load_backbone_weights(self, state, ignore=("fc.",), may_miss=("project.",))

    def forward(self, images: Tensor) -> Tensor:
        """(N, in_channels, H, W) -> (N, out_dim) latent ``z_I``."""
        return self.project(super().forward(self.normalise(images)))
