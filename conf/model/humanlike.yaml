# Human-like training (paper section III-D): the imitation model as the generator of
# drivelets, a discriminator on drivelets, generator loss = imitation + lambda * -log D.
# Manual optimisation: the module clips both networks itself with imitation.yaml's
# gradient_clip_val (every other model is clipped by the Trainer with the same value).
defaults:
  - imitation
  - discriminator: fc
  - _self_

_target_: semdrive.training.humanlike.HumanLikeModule
discriminator_lr: 1.0e-3     # the driving model's rate: at 1e-4 the discriminator hardly
                             # learns in 500 steps (the report's discriminator section)
adversarial_weight: 0.1     # lambda; the paper does not give its value
