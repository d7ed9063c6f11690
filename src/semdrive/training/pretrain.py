"""Pre-training one encoder alone, before it joins a driving model.

An encoder of a single step's input (the ResNet18 on the current camera frame, AlexNet on
the current render, the FC on ``n_t``) gets a linear head that predicts the t+1 s
(steering, speed) and is trained by SmoothL1. Its state dict then loads as the
``weights_path`` of the same encoder class inside a driving model (the head is dropped).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from lightning.pytorch import LightningModule
from torch import Tensor, nn

from semdrive.models.batch import SIGNALS, DrivingBatch
from semdrive.training.imitation import trainable


class EncoderPretrainModule(LightningModule):
    """``encoder(batch[input_key][:, -1])`` -> linear -> t+1 s action, SmoothL1.

    Args:
        encoder: any module with an ``out_dim`` that maps one step's input to a latent.
        input_key: the batch entry it reads: ``camera``, ``here``, ``tomtom`` or ``features``.
        lr: Adam learning rate.
    """

    def __init__(self, encoder: nn.Module, input_key: str, lr: float = 1e-4) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["encoder"])
        self.encoder = encoder
        self.head = nn.Linear(encoder.out_dim, len(SIGNALS))
        self.input_key = input_key
        self.lr = lr

    def forward(self, batch: DrivingBatch) -> Tensor:
        """(B, 2) normalised (steering, speed) at t+1 s."""
        return self.head(self.encoder(batch[self.input_key][:, -1]))

    def _loss(self, batch: DrivingBatch, stage: str) -> Tensor:
        loss = F.smooth_l1_loss(self(batch), batch["target"][:, 0])
        self.log(f"{stage}/loss", loss, on_epoch=True, batch_size=len(batch["target"]))
        return loss

    def training_step(self, batch: DrivingBatch, batch_idx: int) -> Tensor:
        return self._loss(batch, "train")

    def validation_step(self, batch: DrivingBatch, batch_idx: int) -> None:
        self._loss(batch, "val")

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(trainable(self), lr=self.lr)
