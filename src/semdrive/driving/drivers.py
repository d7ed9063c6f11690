"""Who drives: a trained model, or one of the two reference drivers.

- :class:`ModelDriver`: a trained :class:`~semdrive.models.driving.DrivingModel` on its K-step
  history (the same batch keys, layouts and normalisation as in training), its predicted
  steering-wheel angle and speed turned into motion by :mod:`semdrive.driving.vehicle`.
- ``human``: the recorded human's poses replayed (the harness's sanity check: it must score
  100 % route completion and autonomy with no infraction).
- ``sumo``: SUMO's own car-following and lane-keeping driver on the human's route (a
  rule-based reference, with SUMO's default passenger type, not the human profiles).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from omegaconf import DictConfig

from semdrive.dataset.datamodule import images_to_float
from semdrive.experiment import evaluated_checkpoint, prepare
from semdrive.models.driving import DrivingModel

log = logging.getLogger(__name__)

Mode = Literal["model", "replay", "sumo"]
CAMERA_KEYS = ("camera", "camera_features", "flow", "masks")
ROUTE_KEYS = ("features", "here", "tomtom")
REFERENCE_DRIVERS = ("human", "sumo")


@dataclass
class Reference:
    """A reference driver: ``human`` (replay) or ``sumo`` (SUMO drives)."""

    name: str

    @property
    def mode(self) -> Mode:
        return "replay" if self.name == "human" else "sumo"

    kind: str = "reference"
    experiment: str | None = None
    seed: int | None = None
    camera_keys: tuple[str, ...] = ()
    route_keys: tuple[str, ...] = ()


class ModelDriver:
    """A trained driving model with its rolling input history.

    ``spacing``: steps between the model's history entries as pushed (the shards' history
    stride divided by how often the harness perceives)."""

    mode: Mode = "model"
    kind = "model"

    def __init__(
        self, net: DrivingModel, history: int, spacing: int, name: str, seed: int | None = None
    ) -> None:
        self.net = net.eval()
        self.history = history
        self.spacing = spacing
        self.name = name
        self.experiment = name
        self.seed = seed
        inputs = set(net.inputs)
        self.camera_keys = tuple(k for k in CAMERA_KEYS if k in inputs)
        self.route_keys = tuple(k for k in ROUTE_KEYS if k in inputs)
        self.buffer: deque[Mapping[str, np.ndarray]] = deque(maxlen=(history - 1) * spacing + 1)

    def reset(self) -> None:
        self.buffer.clear()

    def push(self, inputs: Mapping[str, np.ndarray]) -> None:
        """One perceived step's inputs (camera and route keys, unbatched)."""
        self.buffer.append(inputs)

    @property
    def ready(self) -> bool:
        """Whether the K-step history is full."""
        return len(self.buffer) == self.buffer.maxlen

    def batch(self) -> dict[str, torch.Tensor]:
        """The K-step history as a one-sample batch (oldest first, the current step last)."""
        steps = list(self.buffer)[:: self.spacing]
        keys = self.camera_keys + self.route_keys
        batch = {k: torch.from_numpy(np.stack([s[k] for s in steps]))[None] for k in keys}
        return images_to_float(batch)

    @torch.inference_mode()
    def predict(self) -> np.ndarray:
        """(3, 2): predicted (steering-wheel deg, speed km/h) at t+1, t+2, t+3 s."""
        return self.net(self.batch()).drivelet_real[0].numpy().astype(np.float64)


def load_model_driver(cfg: DictConfig, perceive_every_n_steps: int) -> ModelDriver:
    """The experiment's evaluated checkpoint (``best.ckpt``, the lowest validation loss, as
    evaluation and the report use) as a driver, built through the training config."""
    checkpoint = evaluated_checkpoint(cfg.checkpoint_dir)
    cfg, datamodule, module = prepare(cfg)
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)["state_dict"]
    module.load_state_dict(state)
    stride = int(datamodule.stats.stride)
    if stride % perceive_every_n_steps:
        raise ValueError(
            f"the model's history stride ({stride} steps) must be a multiple of "
            f"drive.perceive_every_n_steps ({perceive_every_n_steps})"
        )
    log.info("driver %s: %s, inputs %s", cfg.experiment.name, checkpoint, module.net.inputs)
    return ModelDriver(
        module.net,
        int(datamodule.history),
        stride // perceive_every_n_steps,
        str(cfg.experiment.name),
        int(cfg.seed),
    )
