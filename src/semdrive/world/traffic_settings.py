"""The ``traffic:`` section of a world config (background demand, pedestrians, the ego).

Its own module because the simulation and each of its collaborators (demand, pedestrians,
ego controller) read it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from semdrive.config import known_values
from semdrive.world.sumo_terms import VEHICLE_CLASSES


@dataclass(frozen=True)
class TrafficSettings:
    """The ``traffic:`` section of a world config. The first five keys are in the world
    configs; the others are optional (defaults here) and may be added there."""

    step_s: float = 0.1
    warmup_s: float = 60.0  # background traffic runs this long before the ego departs
    vehicles_per_hour_per_km2: float = 600.0  # departures per hour per km² of road cells
    pedestrians_per_hour_per_km2: float = 1500.0  # same, per km² of walkable cells
    lanechange_duration_s: float = 3.0  # SUMO --lanechange.duration (continuous changes)
    # shares of background vehicle kinds
    vehicle_mix: tuple[tuple[str, float], ...] = (
        ("car", 0.86),
        ("truck", 0.05),
        ("bus", 0.04),
        ("motorcycle", 0.05),
    )
    vehicle_max_trip_m: float = 3000.0  # straight-line length of background trips (max)
    pedestrian_max_walk_m: float = 600.0  # straight-line length of walks (max)
    pedestrian_radius_m: float = 350.0  # pedestrians are simulated this close to the ego
    pedestrian_clearance_m: float = 60.0  # new walks start at least this far from the ego
    pedestrian_model: str = "striping"  # SUMO --pedestrian.model
    agent_radius_m: float = 120.0  # agents reported in a frame
    signal_radius_m: float = 150.0  # traffic lights reported in a frame
    spawn_clearance_m: float = 150.0  # no vehicle departs this close to the ego
    ego_turn_probability: float = 0.3  # the ego turns at a junction where it can (errands)
    ego_unblock_after_s: float = 45.0  # ego standing this long (no red light): unblock it
    background_max_wait_s: float = 180.0  # background vehicles standing longer: removed

    @classmethod
    def from_config(cls, traffic: Mapping[str, Any]) -> TrafficSettings:
        values = known_values(cls, traffic, "world.traffic")
        known = set(cls.__dataclass_fields__)
        if "vehicle_mix" in values:
            mix = dict(values["vehicle_mix"])
            bad = set(mix) - set(VEHICLE_CLASSES)
            if bad:
                raise ValueError(f"vehicle_mix: unknown kinds {sorted(bad)}")
            values["vehicle_mix"] = tuple((k, float(v)) for k, v in mix.items())
        for key in known - {"vehicle_mix", "pedestrian_model"}:
            if key in values:
                values[key] = float(values[key])
        settings = cls(**values)
        if settings.step_s <= 0 or settings.warmup_s < 0:
            raise ValueError("traffic: step_s must be > 0 and warmup_s >= 0")
        return settings
