"""Imitation learning: the LightningModule of the models without the human-like module.

A thin wrapper: the :class:`~semdrive.models.driving.DrivingModel` owns the loss; this module
adds the optimiser (Adam; the paper's lr 1e-4 by default) with a warm-up + cosine schedule
(:mod:`semdrive.training.schedule`) and the logging, including the paper's accuracy metrics on
the validation split in real units.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from lightning.pytorch import LightningModule
from torchmetrics import MeanSquaredError

from semdrive.contracts import CITYSCAPES_CLASSES, MODEL_RECORD_KEY
from semdrive.models.batch import DrivingBatch
from semdrive.models.driving import DrivingModel, DrivingPrediction
from semdrive.training.schedule import WarmupCosine

#: The classes whose mask the counterfactual probe zeroes: a light's state and the people at
#: a crossing are what a model should slow down for (the report's attention section).
PROBED_CLASSES = ("traffic light", "person")


class ImitationModule(LightningModule):
    """Trains ``net`` by SmoothL1 imitation of the human drivelet.

    Logs ``train/loss`` (+ its t+1 s and drivelet terms), ``val/loss``, and at t+1 s
    ``val/mse_steering_deg2`` (A_delta, degrees squared) and ``val/mse_speed_kmh2`` (A_v,
    (km/h) squared). ``gradient_clip_val``: the max gradient norm (``None``: none), the same
    for every model; the Trainer applies it (a manual-optimisation subclass, itself).
    """

    def __init__(
        self,
        net: DrivingModel,
        lr: float = 1e-4,
        warmup_fraction: float = 0.05,
        min_lr_factor: float = 0.05,
        gradient_clip_val: float | None = None,
    ) -> None:
        super().__init__()
        # Submodules are saved in the state dict, not as hyper-parameters.
        self.save_hyperparameters(ignore=["net", "discriminator"])
        self.net = net
        self.lr = lr
        self.gradient_clip_val = gradient_clip_val
        self.schedule = WarmupCosine(warmup_fraction, min_lr_factor)
        self.val_mse_steering = MeanSquaredError()
        self.val_mse_speed = MeanSquaredError()

    #: Whether the module trains the driving model against a discriminator.
    human_like = False
    #: What rebuilds this module without the training data (``semdrive.experiment
    #: .model_record``); saved into every checkpoint, so a checkpoint loads on its own.
    model_record: dict[str, Any] | None = None

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self.model_record is not None:
            checkpoint[MODEL_RECORD_KEY] = self.model_record

    def describe(self) -> dict[str, object]:
        """The model's parts (the driving model's and the training's), as the run's
        ``model_parts`` tag: what the report's part columns show."""
        return {**self.net.describe(), "human_like": self.human_like}

    def forward(self, batch: DrivingBatch) -> DrivingPrediction:
        return self.net(batch)

    def training_step(self, batch: DrivingBatch, batch_idx: int) -> torch.Tensor:
        losses = self.net.compute_loss(batch, self.net(batch))
        self._log_all("train", losses, batch)
        return losses["loss"]

    def validation_step(self, batch: DrivingBatch, batch_idx: int) -> None:
        self._validate(batch)

    def _validate(self, batch: DrivingBatch) -> DrivingPrediction:
        prediction = self.net(batch)
        self._log_all("val", self.net.compute_loss(batch, prediction), batch)
        human = self.net.to_real_units(batch["target"][:, 0])
        self.val_mse_steering(prediction.steering_deg, human[:, 0])
        self.val_mse_speed(prediction.speed_kmh, human[:, 1])
        size = len(batch["target"])
        self.log("val/mse_steering_deg2", self.val_mse_steering, batch_size=size)
        self.log("val/mse_speed_kmh2", self.val_mse_speed, batch_size=size)
        return prediction

    def predict_step(self, batch: DrivingBatch, batch_idx: int) -> dict[str, Any]:
        """What the evaluation tabulates of a batch (semdrive.evaluation.predict): where the
        samples are, the human's and the predicted drivelet in real units, and the attention
        weights of step t (``None`` without attention), all on the CPU."""
        prediction = self.net(batch)
        attention = prediction.attention
        return {
            "meta": batch["meta"],
            "human": batch["target_raw"].cpu(),
            "drivelet": prediction.drivelet_real.cpu(),
            "attention": None if attention is None else attention[:, -1].cpu(),
            "speed_without": self.speed_without_classes(batch),
        }

    def speed_without_classes(self, batch: DrivingBatch) -> dict[str, torch.Tensor] | None:
        """The counterfactual probe of the mask models: the t+1 s speed (km/h) predicted with
        one class's confidence mask zeroed at every history step, per class of
        :data:`PROBED_CLASSES`; None for a model without masks."""
        if "masks" not in self.net.inputs:
            return None
        out = {}
        for name in PROBED_CLASSES:
            masks = batch["masks"].clone()
            masks[:, :, CITYSCAPES_CLASSES.index(name)] = 0.0
            drivelet = self.net({**batch, "masks": masks}).drivelet_real
            out[name.replace(" ", "_")] = drivelet[:, 0, 1].cpu()
        return out

    def configure_optimizers(self) -> dict:
        optimizer = torch.optim.Adam(trainable(self.net), lr=self.lr)
        return {"optimizer": optimizer, "lr_scheduler": self._step_schedule(optimizer)}

    def _step_schedule(self, optimizer: torch.optim.Optimizer) -> dict:
        """The warm-up + cosine schedule over the trainer's planned steps, stepped per step."""
        total = self.trainer.estimated_stepping_batches if self._trainer is not None else 1
        total = int(total) if math.isfinite(total) else 1
        return {"scheduler": self.schedule.scheduler(optimizer, total), "interval": "step"}

    def _log_all(self, stage: str, values: dict[str, torch.Tensor], batch: DrivingBatch) -> None:
        on_step = stage == "train"
        self.log_dict(
            {f"{stage}/{name}": value.detach() for name, value in values.items()},
            on_step=on_step,
            on_epoch=True,
            prog_bar=False,
            batch_size=len(batch["target"]),
        )


def trainable(module: torch.nn.Module) -> list[torch.nn.Parameter]:
    """Parameters that train: the frozen segmentation network stays out of the optimiser."""
    return [p for p in module.parameters() if p.requires_grad]
