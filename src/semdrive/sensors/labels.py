"""The 19 Cityscapes train ids used by the camera's label images.

The embedded world labels every camera pixel with the Cityscapes *train* ids (not the
34 raw ids), so a segmentation network trained on the embedded frames and one
trained on Cityscapes share one output space. ``VOID`` (255) is reserved for pixels
that belong to none of the 19 classes; the renderer itself never emits it.
"""

from __future__ import annotations

import numpy as np

# The class list and VOID are the project's contract; the camera and the tests read them here
# next to the train ids and colours.
from semdrive.contracts import CITYSCAPES_CLASSES as CITYSCAPES_CLASSES
from semdrive.contracts import NUM_CLASSES as NUM_CLASSES
from semdrive.contracts import VOID as VOID

ROAD = 0
SIDEWALK = 1
BUILDING = 2
WALL = 3
FENCE = 4
POLE = 5
TRAFFIC_LIGHT = 6
TRAFFIC_SIGN = 7
VEGETATION = 8
TERRAIN = 9
SKY = 10
PERSON = 11
RIDER = 12
CAR = 13
TRUCK = 14
BUS = 15
TRAIN = 16
MOTORCYCLE = 17
BICYCLE = 18
# The standard Cityscapes colours (RGB) of the 19 train ids, for visualising labels.
CITYSCAPES_PALETTE: tuple[tuple[int, int, int], ...] = (
    (128, 64, 128),
    (244, 35, 232),
    (70, 70, 70),
    (102, 102, 156),
    (190, 153, 153),
    (153, 153, 153),
    (250, 170, 30),
    (220, 220, 0),
    (107, 142, 35),
    (152, 251, 152),
    (70, 130, 180),
    (220, 20, 60),
    (255, 0, 0),
    (0, 0, 142),
    (0, 0, 70),
    (0, 60, 100),
    (0, 80, 100),
    (0, 0, 230),
    (119, 11, 32),
)
VOID_COLOUR: tuple[int, int, int] = (0, 0, 0)

# Labels that stand for a road user (used e.g. to mask dynamic objects).
DYNAMIC_CLASSES: frozenset[int] = frozenset(
    {PERSON, RIDER, CAR, TRUCK, BUS, TRAIN, MOTORCYCLE, BICYCLE}
)

# Agent kinds of ``semdrive.world.state.AgentState`` -> train id.
AGENT_KIND_LABELS: dict[str, int] = {
    "car": CAR,
    "truck": TRUCK,
    "bus": BUS,
    "train": TRAIN,
    "tram": TRAIN,
    "motorcycle": MOTORCYCLE,
    "bicycle": BICYCLE,
    "person": PERSON,
}


def palette_lut() -> np.ndarray:
    """A (256, 3) uint8 look-up table: train id -> colour, void and unused ids black."""
    lut = np.zeros((256, 3), np.uint8)
    lut[:] = VOID_COLOUR
    lut[:NUM_CLASSES] = np.asarray(CITYSCAPES_PALETTE, np.uint8)
    return lut


_LUT = palette_lut()


def colorize(labels: np.ndarray) -> np.ndarray:
    """Colour a (H, W) train-id image with the Cityscapes palette -> (H, W, 3) uint8 RGB."""
    return _LUT[np.asarray(labels, np.uint8)]
