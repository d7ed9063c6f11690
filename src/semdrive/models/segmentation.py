"""Frozen semantic segmentation: 19 Cityscapes confidence masks per camera frame.

The paper removes the argmax of a Cityscapes-trained segmentation network and uses its
per-class confidences as masks ``CM_i``. The network is frozen: the driving loss must not
change what it recognises, only how the driving model weighs the classes.

The network itself comes from the ``segmentation`` stage
(:func:`semdrive.perception.segmentation.load_segmentation`: the stage's ``model.pt`` or a
Cityscapes state dict from a local file), but any module with the same input and output
works here.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semdrive.contracts import NUM_CLASSES


class SegmentationMasks(nn.Module):
    """Softmax confidence masks of a frozen segmentation network.

    Args:
        network: any module mapping RGB in [0, 1] (N, 3, H, W) to class logits
            (N, num_classes, h, w), or to a dict with the logits under ``"out"`` (a bare
            torchvision model). Like every image module of the project it takes [0, 1] RGB
            and normalises inside. Logits at another resolution are resized to the frame's.
        num_classes: 19 Cityscapes train ids.
    """

    def __init__(self, network: nn.Module, num_classes: int = NUM_CLASSES) -> None:
        super().__init__()
        self.network = network.requires_grad_(False).eval()
        self.num_classes = num_classes

    def train(self, mode: bool = True) -> SegmentationMasks:
        """Keep the network in eval mode: training the driving model must not even move
        its batch-norm statistics."""
        super().train(mode)
        self.network.eval()
        return self

    @torch.no_grad()
    def forward(self, images: Tensor) -> Tensor:
        """(N, 3, H, W) RGB in [0, 1] -> (N, num_classes, H, W) confidences summing to 1."""
        logits = self.network(images)
        if isinstance(logits, Mapping):
            logits = logits["out"]
        if logits.shape[1] != self.num_classes:
            raise ValueError(
                f"segmentation gives {logits.shape[1]} classes, not {self.num_classes}"
            )
        if logits.shape[-2:] != images.shape[-2:]:
            logits = F.interpolate(
                logits, size=images.shape[-2:], mode="bilinear", align_corners=False
            )
        return logits.softmax(dim=1)


class CachedMasks(nn.Module):
    """Confidence masks that the ``perception`` stage computed once per frame (the batch's
    ``masks``, float in [0, 1] on the training device): the same frozen network as
    :class:`SegmentationMasks`, run ahead of training instead of at every step."""

    def __init__(self, num_classes: int = NUM_CLASSES) -> None:
        super().__init__()
        self.num_classes = num_classes

    def forward(self, masks: Tensor) -> Tensor:
        """(..., num_classes, h, w) cached masks, checked and passed on."""
        if masks.shape[-3] != self.num_classes:
            raise ValueError(
                f"the cache holds {masks.shape[-3]} mask classes, not {self.num_classes}"
            )
        return masks
