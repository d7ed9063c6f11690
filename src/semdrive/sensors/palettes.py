"""Body colours of the vehicles and persons the camera draws.

An agent's colour is derived from its SUMO id (not drawn at random), so it stays the same over
a whole route and across runs of the same seed, and the images are reproducible.
"""

from __future__ import annotations

import zlib

# Plausible body colours (cars: the usual Nordic mix, buses: HSL blue/white, persons: clothes).
PALETTES: dict[str, list[tuple[int, int, int]]] = {
    "car": [
        (235, 235, 235),
        (20, 20, 22),
        (160, 163, 168),
        (95, 98, 104),
        (30, 60, 130),
        (150, 20, 25),
        (25, 70, 45),
        (190, 175, 145),
        (110, 30, 40),
        (200, 200, 205),
    ],
    "truck": [(230, 230, 230), (200, 30, 30), (40, 80, 160), (230, 180, 30), (70, 70, 70)],
    "bus": [(0, 122, 201), (240, 240, 240), (0, 100, 170)],
    "motorcycle": [(20, 20, 20), (180, 20, 20), (230, 120, 20), (40, 40, 150)],
    "bicycle": [(20, 20, 20), (40, 120, 40), (200, 200, 200)],
    "person": [
        (40, 40, 45),
        (30, 45, 90),
        (120, 30, 30),
        (150, 130, 100),
        (60, 90, 60),
        (200, 200, 200),
        (170, 80, 20),
    ],
}


def agent_colour(agent_id: str, kind: str) -> tuple[int, int, int]:
    """A colour that stays the same for an agent over the whole route (and across runs)."""
    palette = PALETTES.get(kind, PALETTES["car"])
    return palette[zlib.crc32(agent_id.encode("utf-8")) % len(palette)]
