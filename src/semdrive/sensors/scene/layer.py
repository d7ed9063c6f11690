"""What every scene layer shares: the ``SceneLayer`` protocol, rng streams, solid parts.

A layer reads the net / OSM inputs from the builder, adds flat polygons to its ground
layers and solids as ``Batch``es of ``Part``s, and may leave results for later layers
(car edges, footprints, tree sites). ``finalise`` turns the batches into CSR arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from semdrive.sensors.scene.builder import SceneBuilder


class SceneLayer(Protocol):
    """One kind of scene content; the builder runs its layers in a fixed order."""

    def build(self, scene: SceneBuilder) -> None:
        """Add this layer's ground polygons and solid batches to ``scene``."""
        ...


class RngStream(IntEnum):
    """One seeded stream per kind of random choice, so a change to one leaves the others."""

    BUILDING_LOOKS = 1  # heights of untagged buildings, facade colours
    OSM_TREES = 2  # sizes of OSM trees and tree rows
    ROADSIDE_SITES = 3  # where roadside trees and street lamps stand
    ROADSIDE_TREES = 4  # sizes of the roadside trees
    FOREST_TREES = 10  # positions and sizes of trees in forests
    PARK_TREES = 11  # ... in parks
    SCRUB_BUSHES = 12  # ... and bushes in scrub


@dataclass
class Part:
    """One polygon of each of G groups, all with the same vertex count."""

    xyz: np.ndarray  # (G, n, 3)
    mat: np.ndarray  # (G,)
    normal: np.ndarray | None = None  # (G, 3); None = two-sided
    u: np.ndarray | None = None  # (G, n) billboard offsets
    lod_f: np.ndarray | float = math.inf
    lamp: np.ndarray | None = None
    mask: np.ndarray | None = None  # (G,) polygon present


@dataclass
class Batch:
    """G solid groups (culling and painter's units) and their parts, drawn in part order."""

    a: np.ndarray  # (G, 2) anchor / segment start
    b: np.ndarray  # (G, 2) segment end (== a for point objects)
    radius: np.ndarray  # (G,) float32
    parts: list[Part]
