"""LightningModules that train the driving models (built from Hydra configs by
:mod:`semdrive.experiment`) and the training run.

- :class:`ImitationModule`: SmoothL1 imitation (models 1-6 and the baselines).
- :class:`HumanLikeModule`: imitation + adversarial drivelet loss (models 7 and 8).
- :class:`EncoderPretrainModule`: one encoder alone, before it joins a driving model.
"""

from semdrive.training.humanlike import HumanLikeModule
from semdrive.training.imitation import ImitationModule
from semdrive.training.pretrain import EncoderPretrainModule
from semdrive.training.reproducibility import make_deterministic

__all__ = [
    "EncoderPretrainModule",
    "HumanLikeModule",
    "ImitationModule",
    "make_deterministic",
]
