"""Front-camera module: a per-frame CNN and an LSTM over the K frames of history.

A single image does not show motion, so the paper encodes each of the last K frames into
``z_I`` and runs an LSTM (64 hidden states) over them. Three input variants share this
module, chosen by what it is given:

- plain (models 1-4, 7): the CNN reads RGB.
- ``masks`` (model 5, "segmask"): the CNN reads RGB + the 19 confidence masks of a frozen
  segmentation network, 22 channels.
- ``masks`` + ``attention`` (models 6, 8): the masks are first weighted per class by the
  map attention ``a_t = f(n_t, h_{t-1})``. Because ``a_t`` depends on the LSTM state of the
  previous step, the CNN then runs step by step inside the LSTM loop; without attention all
  K frames go through the CNN as one batch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor, nn

from semdrive.models.attention import MapAttention
from semdrive.models.backbones import ResNet18Encoder
from semdrive.models.segmentation import SegmentationMasks


class CameraOutput(NamedTuple):
    """What the front-camera module hands to the control heads and the evaluator."""

    #: (B, out_dim): ``[z_I,t, h_t]`` (or ``h_t`` alone), the control heads' camera input.
    features: Tensor
    #: (B, K, num_classes) promotion weights ``a_t`` per step, or ``None`` without attention.
    attention: Tensor | None


class FrontCamera(nn.Module):
    """ResNet18 per frame -> ``z_I`` -> LSTM(64) over the history.

    Args:
        encoder: builds the per-frame CNN for a given number of input channels (3, or 3 +
            the mask classes); it must expose ``out_dim``. Hydra passes a partial of
            :class:`ResNet18Encoder`.
        lstm_hidden: LSTM hidden size (64 in the paper).
        masks: frozen segmentation confidence masks appended to the RGB channels.
        attention: map attention that weighs the masks; needs ``masks``.
        latent_to_control: give the control heads ``[z_I,t, h_t]`` as the paper does, or
            ``h_t`` only, as in the FCN-LSTM of Xu et al. 2017.
    """

    def __init__(
        self,
        encoder: Callable[..., nn.Module] = ResNet18Encoder,
        lstm_hidden: int = 64,
        masks: SegmentationMasks | None = None,
        attention: MapAttention | None = None,
        latent_to_control: bool = True,
    ) -> None:
        super().__init__()
        if attention is not None:
            if masks is None:
                raise ValueError("map attention weighs segmentation masks: give masks too")
            if attention.num_classes != masks.num_classes:
                raise ValueError(
                    f"attention weighs {attention.num_classes} classes, "
                    f"segmentation gives {masks.num_classes}"
                )
            if attention.hidden_dim != lstm_hidden:
                raise ValueError(
                    f"attention reads h_(t-1) of width {attention.hidden_dim}, "
                    f"the LSTM has {lstm_hidden}"
                )
        self.masks = masks
        self.attention = attention
        in_channels = 3 + (masks.num_classes if masks is not None else 0)
        self.encoder = encoder(in_channels=in_channels)
        self.lstm = nn.LSTMCell(self.encoder.out_dim, lstm_hidden)
        self.lstm_hidden = lstm_hidden
        self.latent_to_control = latent_to_control
        self.out_dim = lstm_hidden + (self.encoder.out_dim if latent_to_control else 0)

    def forward(self, frames: Tensor, map_features: Tensor | None = None) -> CameraOutput:
        """``frames`` (B, K, 3, H, W) RGB in [0, 1]; ``map_features`` (B, K, F) ``n_t``, needed
        with attention only."""
        batch, history = frames.shape[:2]
        rgb = frames.flatten(0, 1)  # (B*K, 3, H, W)
        masks = None if self.masks is None else self.masks(rgb)
        if self.attention is None:
            images = rgb if masks is None else torch.cat([rgb, masks], dim=1)
            latents = self.encoder(images).unflatten(0, (batch, history))
            hidden = self._run_lstm(latents)
            return CameraOutput(self._control_input(latents[:, -1], hidden), None)
        if map_features is None:
            raise ValueError("map attention needs the semantic map features n_t")
        return self._attend_step_by_step(
            rgb.unflatten(0, (batch, history)), masks.unflatten(0, (batch, history)), map_features
        )

    def _attend_step_by_step(
        self, rgb: Tensor, masks: Tensor, map_features: Tensor
    ) -> CameraOutput:
        hidden, cell = self._initial_state(rgb)
        weights = []
        for step in range(rgb.shape[1]):
            a_t = self.attention(map_features[:, step], hidden)
            promoted = self.attention.promote(a_t, masks[:, step])
            latent = self.encoder(torch.cat([rgb[:, step], promoted], dim=1))
            hidden, cell = self.lstm(latent, (hidden, cell))
            weights.append(a_t)
        return CameraOutput(self._control_input(latent, hidden), torch.stack(weights, dim=1))

    def _run_lstm(self, latents: Tensor) -> Tensor:
        hidden, cell = self._initial_state(latents)
        for step in range(latents.shape[1]):
            hidden, cell = self.lstm(latents[:, step], (hidden, cell))
        return hidden

    def _initial_state(self, like: Tensor) -> tuple[Tensor, Tensor]:
        zeros = like.new_zeros(like.shape[0], self.lstm_hidden)
        return zeros, zeros

    def _control_input(self, latent: Tensor, hidden: Tensor) -> Tensor:
        return torch.cat([latent, hidden], dim=1) if self.latent_to_control else hidden
