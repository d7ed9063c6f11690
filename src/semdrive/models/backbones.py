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

    def forward(self, images: Tensor, masks: Tensor | None = None) -> Tensor:
        """(N, 3, H, W) RGB and optional (N, in_channels - 3, H, W) masks -> (N, out_dim)
        latent ``z_I``."""
        if masks is not None:
            images = torch.cat([images, masks], dim=1)
        return self.project(super().forward(self.normalise(images)))


class CachedFrameEncoder(nn.Module):
    """Per-frame latent ``z_I`` from the perception cache instead of pixels.

    Reads what the ``perception`` stage wrote once per frame (:mod:`semdrive.perception.cache`):
    the pooled backbone features of the segmentation network (frozen; trained on the world's
    label images of the training routes, the project's offline stand-in for the paper's
    pretrained ResNet), the optical flow from the previous frame and, in the mask models,
    the (promoted) confidence masks. What trains: a 1x1 projection of the features and a
    small CNN over flow + masks, fused by one linear layer. A CPU step then costs a few
    small layers instead of a ResNet18 per frame.

    Args:
        mask_classes: confidence-mask channels the CNN reads besides the flow (0 or 19).
        latent_dim: width of ``z_I``.
        feature_channels: channels of the cached backbone features.
        feature_grid: (width, height) cells of the cached features; ``None`` = (4, 2), the
            perception stage's default.
        mask_size: (width, height) of the cached masks and flow; ``None`` = (32, 18).
        projection_channels: channels the features are projected to, per cell.
        cnn_channels: channels of the two stride-2 convolutions over flow + masks.
        flow: read the optical flow (motion, hence speed); ``False`` = masks only.
    """

    def __init__(
        self,
        mask_classes: int = 0,
        latent_dim: int = 256,
        feature_channels: int = 960,
        feature_grid: tuple[int, int] | None = None,
        mask_size: tuple[int, int] | None = None,
        projection_channels: int = 32,
        cnn_channels: tuple[int, int] = (32, 64),
        flow: bool = True,
    ) -> None:
        super().__init__()
        self.mask_classes = mask_classes
        self.flow = flow
        grid_w, grid_h = feature_grid or (4, 2)
        mask_size = mask_size or (32, 18)
        self.project_features = nn.Sequential(
            nn.Conv2d(feature_channels, projection_channels, 1), nn.ReLU(inplace=True), nn.Flatten()
        )
        width = projection_channels * grid_w * grid_h
        spatial = mask_classes + (2 if flow else 0)
        self.spatial: nn.Module | None = None
        if spatial:
            first, second = cnn_channels
            self.spatial = nn.Sequential(
                nn.Conv2d(spatial, first, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(first, second, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.Flatten(),
            )  # fmt: skip
            mask_w, mask_h = mask_size
            with torch.no_grad():
                width += self.spatial(torch.zeros(1, spatial, mask_h, mask_w)).shape[1]
        self.fuse = nn.Sequential(nn.Linear(width, latent_dim), nn.ReLU(inplace=True))
        self.out_dim = latent_dim

    def forward(self, features: Tensor, flow: Tensor, masks: Tensor | None = None) -> Tensor:
        """(N, C, gh, gw) features, (N, 2, mh, mw) flow, (N, mask_classes, mh, mw) masks ->
        (N, latent_dim)."""
        parts = [self.project_features(features)]
        if self.spatial is not None:
            spatial = [flow] if self.flow else []
            if self.mask_classes:
                if masks is None:
                    raise ValueError(f"this encoder reads {self.mask_classes} mask channels")
                spatial.append(masks)
            parts.append(self.spatial(torch.cat(spatial, dim=1)))
        return self.fuse(torch.cat(parts, dim=1))
