# @package model.discriminator
# Human-like module (paper IV-A.6): discriminator FC 10-10-10 + logit on a drivelet.
_target_: semdrive.models.discriminator.DriveletDiscriminator
hidden: [10, 10, 10]
horizon: 3
