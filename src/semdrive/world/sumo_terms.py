"""SUMO's vocabulary as the traffic modules use it, and how it maps onto the frames' terms.

Shared by the background demand, the ego controller and the frame extraction, so that each
of them names the ego, the vehicle classes and the signal states the same way.
"""

from __future__ import annotations

import math

#: SUMO vehicle id of the ego (background vehicles are ``v<n>``, persons ``p<n>``).
EGO_ID = "ego"

# Background vehicle kinds (as in ``traffic.vehicle_mix``) and their SUMO vClass.
VEHICLE_CLASSES = {"car": "passenger", "truck": "truck", "bus": "bus", "motorcycle": "motorcycle"}

# SUMO vClass -> the agent kind reported to the camera.
KIND_OF_VCLASS = {
    "passenger": "car",
    "private": "car",
    "taxi": "car",
    "evehicle": "car",
    "emergency": "car",
    "authority": "car",
    "delivery": "truck",
    "truck": "truck",
    "trailer": "truck",
    "bus": "bus",
    "coach": "bus",
    "motorcycle": "motorcycle",
    "moped": "motorcycle",
    "bicycle": "bicycle",
    "pedestrian": "person",
}

_SIGNAL_STATE = {
    "G": "g",
    "g": "g",
    "y": "y",
    "Y": "y",
    "r": "r",
    "R": "r",
    "u": "r",
    "s": "r",  # green right-turn arrow: stop first, like red
    "o": "g",  # off, blinking: no signal to obey
    "O": "g",
}


def signal_char(state: str) -> str:
    """SUMO link state character -> 'r' | 'y' | 'g'."""
    return _SIGNAL_STATE.get(state, "r")


def heading_of(sumo_angle_deg: float) -> float:
    """SUMO's angle (degrees, 0 = north, clockwise) -> heading (rad, 0 = east, counter-
    clockwise), the frames' convention."""
    return math.radians(90.0 - sumo_angle_deg)


def bumper_to_centre(
    x: float, y: float, heading_rad: float, length_m: float
) -> tuple[float, float]:
    """SUMO reports a vehicle's front bumper; the frames report its centre."""
    return (
        x - 0.5 * length_m * math.cos(heading_rad),
        y - 0.5 * length_m * math.sin(heading_rad),
    )
