# Human-like training (paper section III-D): the imitation model as the generator of
# drivelets, a discriminator on drivelets, generator loss = imitation + lambda * -log D.
# Manual optimisation, so gradient clipping is configured here, not on the Trainer.
defaults:
  - imitation
  - discriminator: fc
  - _self_

_target_: semdrive.training.humanlike.HumanLikeModule
discriminator_lr: 1.0e-4
adversarial_weight: 0.1     # lambda; the paper does not give its value
gradient_clip_val: 1.0      # max gradient norm, both networks; null = no clipping
