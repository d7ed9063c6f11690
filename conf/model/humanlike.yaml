# Human-like training (paper section III-D): the imitation model as the generator of
# drivelets, a discriminator on drivelets, generator loss = imitation + lambda * -log D.
# Manual optimisation: the module clips both networks itself with imitation.yaml's
# gradient_clip_val (every other model is clipped by the Trainer with the same value).
defaults:
  - imitation
  - discriminator: fc
  - _self_

_target_: semdrive.training.humanlike.HumanLikeModule
discriminator_lr: 3.0e-3     # at 1e-4 (and at 1e-3 with FC 10-10-10) the discriminator
                             # hardly learns in 500 steps (the report's discriminator section)
# lambda; the paper does not give its value. Two probes on the validation split (humanlike,
# seed 0, the discriminator above, 5 epochs): 0.1 gave held-out discriminator accuracy
# 0.61 0.62 0.69 0.55 0.63 (one epoch at the band's edge), 0.01 gave 0.65 0.63 0.71 0.74 0.75
# (inside 0.55-0.85 throughout), at the same best val/loss (0.222 / 0.221). Not yet a sweep
# on validation H.
adversarial_weight: 0.01
