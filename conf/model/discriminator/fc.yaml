# @package model.discriminator
# Human-like module (paper IV-A.6): an FC discriminator + logit on a drivelet. The paper's
# FC 10-10-10 at the driving model's rate (1e-3) stayed at chance on the embedded world (held-out
# accuracy 0.45-0.63 per epoch over 5 epochs, seeds 0-2); two hidden layers of 64 at 3e-3
# (conf/model/humanlike.yaml) play: 0.61-0.75 (seed 0, probes of 2026-12-21).
_target_: semdrive.models.discriminator.DriveletDiscriminator
hidden: [64, 64]
horizon: 3
