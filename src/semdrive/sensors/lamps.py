"""The lamps of a traffic-light head, shared by the scene builder and the camera.

The scene bakes each lamp's dark colour into its material and tags the polygon with
``head * 4 + colour``; the camera lights it from the head's SUMO signal letter. Both
sides must agree on the colour indices and RGB values, so they live here.
"""

from __future__ import annotations

LAMP_RED, LAMP_YELLOW, LAMP_GREEN = 0, 1, 2

LAMP_LIT_RGB = {LAMP_RED: (255, 36, 28), LAMP_YELLOW: (255, 196, 24), LAMP_GREEN: (70, 255, 120)}
LAMP_OFF_RGB = {LAMP_RED: (62, 22, 20), LAMP_YELLOW: (62, 50, 16), LAMP_GREEN: (18, 50, 28)}
