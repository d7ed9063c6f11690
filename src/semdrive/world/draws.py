"""The one weighted random draw that demand, pedestrians and the ego route share.

Every draw takes exactly one number from its seeded stream, so a run is reproducible bit for
bit for a seed (and adding a draw to one stream leaves the others alone).
"""

from __future__ import annotations

import bisect
import random
from collections.abc import Sequence

import numpy as np


def draw_weighted(rng: random.Random, cum_weights: Sequence[float] | np.ndarray) -> int:
    """Index of an item drawn with probability proportional to its weight, given the running
    totals of the weights (``itertools.accumulate`` or ``np.cumsum``)."""
    index = bisect.bisect_left(cum_weights, rng.random() * cum_weights[-1])
    return min(index, len(cum_weights) - 1)
