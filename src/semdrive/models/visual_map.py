"""Visual map module: AlexNet on the rendered route map (HERE-style or TomTom-like).

Following Hecker et al. 2018 the render of the current step goes through AlexNet's
convolutional features. The final fixed 3x3 max-pool is replaced by an adaptive max-pool,
which gives the same result at AlexNet's native 224 px and lets downscaled renders (down
to 31 px) work too; a linear layer then makes the latent ``z_M``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from semdrive.models.layers import ImageNetNormalise, load_backbone_weights, load_state_dict_file

ALEXNET_CHANNELS = 256
#: The smallest render side the two stride-2 max-pools inside AlexNet's features accept.
MIN_RENDER_PX = 31


def alexnet_features() -> nn.Sequential:
    """AlexNet's convolutional part without its last max-pool.

    The layer layout and indices are those of torchvision's ``alexnet().features[:-1]``, so
    ImageNet ``features.*`` weights load; building it directly avoids initialising the 58 M
    classifier parameters that the encoder would throw away.
    """
    return nn.Sequential(
        nn.Conv2d(3, 64, kernel_size=11, stride=4, padding=2),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2),
        nn.Conv2d(64, 192, kernel_size=5, padding=2),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2),
        nn.Conv2d(192, 384, kernel_size=3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(384, 256, kernel_size=3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(256, ALEXNET_CHANNELS, kernel_size=3, padding=1),
        nn.ReLU(inplace=True),
    )


class VisualMapEncoder(nn.Module):
    """AlexNet features -> adaptive max-pool (pool_size x pool_size) -> linear -> ``z_M``.

    Args:
        latent_dim: width of ``z_M``.
        pool_size: spatial cells kept after pooling (6 at AlexNet's native size).
        weights_path: local torchvision ImageNet ``alexnet`` state dict (only its
            ``features.*`` are used) or a checkpoint of this class; ``None`` = random init.
    """

    def __init__(
        self,
        latent_dim: int = 256,
        pool_size: int = 2,
        weights_path: str | Path | None = None,
    ) -> None:
        super().__init__()
        self.normalise = ImageNetNormalise()
        self.features = alexnet_features()
        self.pool = nn.AdaptiveMaxPool2d(pool_size)
        self.project = nn.Sequential(
            nn.Flatten(), nn.Linear(ALEXNET_CHANNELS * pool_size**2, latent_dim), nn.ReLU()
        )
        self.out_dim = latent_dim
        if weights_path is not None:
            with torch.no_grad():
                load_backbone_weights(
                    self,
                    load_state_dict_file(weights_path),
                    ignore=("classifier.", "avgpool."),
                    may_miss=("project.",),
                )

    def forward(self, render: Tensor) -> Tensor:
        """(B, 3, h, w) render in [0, 1] -> (B, latent_dim)."""
        if min(render.shape[-2:]) < MIN_RENDER_PX:
            raise ValueError(
                f"map render {tuple(render.shape[-2:])} is smaller than {MIN_RENDER_PX} px"
            )
        return self.project(self.pool(self.features(self.normalise(render))))
