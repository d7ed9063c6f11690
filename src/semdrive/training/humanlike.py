"""Human-like driving: imitation plus an adversarial drivelet loss (paper section III-D).

The driving model is the generator of drivelets; a discriminator learns to tell human
drivelets from model drivelets. Each training step first updates the discriminator on
the current model drivelets (detached), then the driving model on

    imitation + adversarial_weight * -log D(model drivelet)

so that it drives like the human (imitation) in a way that reads as human as a whole
(adversarial). Two optimisers in one step need manual optimisation in Lightning, and with
it manual gradient clipping.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from semdrive.models.batch import DrivingBatch
from semdrive.models.discriminator import DriveletDiscriminator
from semdrive.models.driving import DrivingModel
from semdrive.training.imitation import ImitationModule, trainable


class HumanLikeModule(ImitationModule):
    """GAN training of ``net`` (generator) against ``discriminator``.

    Args:
        net: the driving model.
        discriminator: human-vs-model drivelet classifier returning logits.
        lr: Adam learning rate of the driving model.
        discriminator_lr: Adam learning rate of the discriminator.
        adversarial_weight: lambda, the weight of ``-log D(model drivelet)`` against the
            imitation loss (the paper does not give its value).
        gradient_clip_val: max gradient norm for both networks; ``None`` = no clipping.

    Logs ``train/d_loss``, ``train/d_accuracy``, ``train/g_loss``, ``train/adversarial_loss``
    and the imitation terms; validation is :class:`ImitationModule`'s plus ``val/d_accuracy``.
    """

    human_like = True

    def __init__(
        self,
        net: DrivingModel,
        discriminator: DriveletDiscriminator,
        lr: float = 1e-4,
        discriminator_lr: float = 1e-4,
        adversarial_weight: float = 0.1,
        gradient_clip_val: float | None = 1.0,
        warmup_fraction: float = 0.05,
        min_lr_factor: float = 0.05,
    ) -> None:
        super().__init__(net, lr, warmup_fraction, min_lr_factor, gradient_clip_val)
        self.automatic_optimization = False
        self.discriminator = discriminator
        self.discriminator_lr = discriminator_lr
        self.adversarial_weight = adversarial_weight

    def training_step(self, batch: DrivingBatch, batch_idx: int) -> Tensor:
        generator_opt, discriminator_opt = self.optimizers()
        prediction = self.net(batch)
        human, machine = batch["target"], prediction.drivelet

        # 1. Discriminator: human drivelets are 1, model drivelets 0.
        human_logits = self.discriminator(human)
        machine_logits = self.discriminator(machine.detach())
        d_loss = 0.5 * (
            F.binary_cross_entropy_with_logits(human_logits, torch.ones_like(human_logits))
            + F.binary_cross_entropy_with_logits(machine_logits, torch.zeros_like(machine_logits))
        )
        self._update(discriminator_opt, d_loss)

        # 2. Generator: imitate, and make the (updated) discriminator call it human.
        with self.toggled_optimizer(generator_opt):  # no gradients into the discriminator
            imitation = self.net.compute_loss(batch, prediction)
            fooled_logits = self.discriminator(machine)
            adversarial = F.binary_cross_entropy_with_logits(
                fooled_logits, torch.ones_like(fooled_logits)
            )  # = mean of -log D(model drivelet)
            g_loss = imitation["loss"] + self.adversarial_weight * adversarial
            self._update(generator_opt, g_loss)

        for scheduler in self.lr_schedulers():  # manual optimisation steps them itself
            scheduler.step()
        accuracy = 0.5 * ((human_logits > 0).float().mean() + (machine_logits < 0).float().mean())
        self._log_all(
            "train",
            {
                **imitation,
                "adversarial_loss": adversarial,
                "g_loss": g_loss,
                "d_loss": d_loss,
                "d_accuracy": accuracy,
            },
            batch,
        )
        return g_loss.detach()

    def validation_step(self, batch: DrivingBatch, batch_idx: int) -> None:
        prediction = self._validate(batch)
        accuracy = discriminator_accuracy(
            self.discriminator(batch["target"]), self.discriminator(prediction.drivelet)
        )
        self.log("val/d_accuracy", accuracy, batch_size=len(batch["target"]))

    def _update(self, optimizer: torch.optim.Optimizer, loss: Tensor) -> None:
        optimizer.zero_grad()
        self.manual_backward(loss)
        if self.gradient_clip_val is not None:
            self.clip_gradients(
                optimizer, gradient_clip_val=self.gradient_clip_val, gradient_clip_algorithm="norm"
            )
        optimizer.step()

    def configure_optimizers(self) -> tuple[list[torch.optim.Optimizer], list[dict]]:
        optimizers = [
            torch.optim.Adam(trainable(self.net), lr=self.lr),
            torch.optim.Adam(trainable(self.discriminator), lr=self.discriminator_lr),
        ]
        return optimizers, [self._step_schedule(opt) for opt in optimizers]


def discriminator_accuracy(human_logits: Tensor, machine_logits: Tensor) -> Tensor:
    """Share of drivelets the discriminator labels right (human > 0, machine < 0), with
    both kinds weighted equally; 0.5 means it cannot tell them apart."""
    return 0.5 * ((human_logits > 0).float().mean() + (machine_logits < 0).float().mean())
