"""Who drives: a trained model, a reference driver, or a trivial driver.

- :class:`ModelDriver`: a trained :class:`~semdrive.models.driving.DrivingModel` on its K-step
  history (the same batch keys, layouts and normalisation as in training), its predicted
  steering-wheel angle and speed turned into motion by :mod:`semdrive.driving.vehicle`.
- ``human``: the recorded human's poses replayed (the harness's sanity check: it must score
  100 % route completion and autonomy with no infraction).
- ``sumo``: SUMO's own car-following and lane-keeping driver on the human's route (a
  rule-based reference, with SUMO's default passenger type, not the human profiles).
- :class:`CommandDriver`: the floors a model must beat in closed loop, through the same
  command interface as a model (a steering-wheel angle and a speed, through the bicycle
  model), blind to the world: ``stand_still`` (0 deg, 0 km/h), ``constant`` (the training
  split's mean steering and speed, Table II's constant row) and ``blind_replay`` (the human's
  CAN steering and speed at the same place along the route, replayed open loop).
"""

from __future__ import annotations

import json
import logging
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from omegaconf import DictConfig

from semdrive.dataset.datamodule import images_to_float
from semdrive.driving.interventions import PathCursor
from semdrive.driving.vehicle import VehicleState
from semdrive.experiment import evaluated_checkpoint, load_trained_module
from semdrive.models.driving import DrivingModel
from semdrive.world.state import AgentState

log = logging.getLogger(__name__)

Mode = Literal["model", "replay", "sumo", "command"]
CAMERA_KEYS = ("camera", "camera_features", "flow", "masks")
ROUTE_KEYS = ("features", "here", "tomtom")
REFERENCE_DRIVERS = ("human", "sumo", "expert")
COMMAND_DRIVERS = ("stand_still", "constant", "blind_replay")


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


@dataclass(frozen=True)
class CommandView:
    """What a command driver may read at one step, filled by the harness: the car, its place
    on the human's path (``path.s_m``, located this step; the rows of the human's log lie at
    ``human_s_m`` along it), the road users and the next signal around it, the lane's limit."""

    t: float
    dt_s: float
    state: VehicleState
    path: PathCursor
    human_s_m: np.ndarray
    human: Mapping[str, np.ndarray]
    agents: Mapping[str, AgentState]
    next_signal: tuple[float | None, str | None]
    speed_limit_mps: float
    ego_length_m: float


@dataclass
class CommandDriver:
    """A driver that reads nothing of the world: each step's command (steering-wheel deg,
    speed km/h) from where the car is along the human's path only (see the module docstring).
    ``mean_command``: the training mean (``constant``)."""

    name: str
    mean_command: tuple[float, float] = (0.0, 0.0)
    mode: Mode = "command"
    kind: str = "trivial"
    experiment: str | None = None
    seed: int | None = None
    camera_keys: tuple[str, ...] = ()
    route_keys: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.name not in COMMAND_DRIVERS:
            raise ValueError(f"command drivers are {COMMAND_DRIVERS}, not {self.name!r}")

    def command(self, view: CommandView) -> tuple[float, float]:
        """(steering-wheel deg, speed km/h) for this step, from the car's place only."""
        if self.name == "stand_still":
            return 0.0, 0.0
        if self.name == "constant":
            return self.mean_command
        at, rows = view.path.s_m, view.human_s_m
        steering = float(np.interp(at, rows, view.human["steering_deg"]))
        return steering, float(np.interp(at, rows, view.human["speed_kmh"]))


def command_driver(name: str, clusters_file: str | Path | None) -> CommandDriver:
    """A trivial driver; ``constant`` reads the training mean command, the ``mean`` (steering
    deg, speed km/h) that the ``clusters`` stage writes to its drivelet clusters file, the one
    Table II's constant row predicts."""
    if name != "constant":
        return CommandDriver(name)
    if clusters_file is None or not Path(clusters_file).is_file():
        raise FileNotFoundError(f"driver=constant needs the clusters file {clusters_file}")
    steering_deg, speed_kmh = json.loads(Path(clusters_file).read_text())["mean"]
    return CommandDriver(name, (float(steering_deg), float(speed_kmh)))


class ModelDriver:
    """A trained driving model with its rolling input history.

    ``spacing``: steps between the model's history entries as pushed (the shards' history
    stride divided by how often the harness perceives); ``masks_from``: where its training
    masks came from (the checkpoint's data contract: ``network`` or the oracle's ``labels``),
    which the camera view computes the same way."""

    mode: Mode = "model"
    kind = "model"

    def __init__(
        self,
        net: DrivingModel,
        history: int,
        spacing: int,
        name: str,
        seed: int | None = None,
        masks_from: str = "network",
    ) -> None:
        self.net = net.eval()
        self.masks_from = masks_from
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
        """(4, 2): predicted (steering-wheel deg, speed km/h) now (row 0: the command the
        car is given) and at t+1, t+2, t+3 s."""
        prediction = self.net(self.batch())
        rows = torch.cat([prediction.command_real[:, None], prediction.drivelet_real], dim=1)
        return rows[0].numpy().astype(np.float64)


def load_model_driver(cfg: DictConfig, perceive_every_n_steps: int) -> ModelDriver:
    """The experiment's evaluated checkpoint (``best.ckpt``, the lowest validation loss, as
    evaluation and the report use) as a driver, built from the checkpoint alone (its model
    config and data contract are in it: no training data is read)."""
    checkpoint = evaluated_checkpoint(cfg.checkpoint_dir)
    module, contract = load_trained_module(checkpoint)
    stride = int(contract["stride"])
    if stride % perceive_every_n_steps:
        raise ValueError(
            f"the model's history stride ({stride} steps) must be a multiple of "
            f"drive.perceive_every_n_steps ({perceive_every_n_steps})"
        )
    log.info("driver %s: %s, inputs %s", cfg.experiment.name, checkpoint, module.net.inputs)
    return ModelDriver(
        module.net,
        int(contract["history"]),
        stride // perceive_every_n_steps,
        str(cfg.experiment.name),
        int(cfg.seed),
        str(contract.get("masks_from", "network")),
    )
