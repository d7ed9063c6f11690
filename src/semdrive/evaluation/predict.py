"""Run a driving model over a split and tabulate what it predicted against the human.

One row per sample: where it is (route, chapter, frame, time), the subsets it belongs to
(``in_S``, ``in_A`` ...), the distances to the next map features, the human's and the
model's (steering, speed) at t+1, t+2, t+3 s, for models with the map attention the
attention weight of every segmentation class at step t, and for models with masks the t+1 s
speed predicted with a class's mask zeroed (``pred_speed_kmh_1s_without_<class>``). The
metrics, the report's figures and a user's own analysis all read this table.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from semdrive.contracts import CITYSCAPES_CLASSES
from semdrive.evaluation.drivelets import HORIZONS_S

log = logging.getLogger(__name__)
#: Drive360 distance columns (metres to the next feature along the route) -> table names.
DISTANCES = {
    "hereSignal": "distance_to_traffic_light_m",
    "herePedestrian": "distance_to_crosswalk_m",
    "hereYield": "distance_to_yield_sign_m",
    "hereIntersection": "distance_to_intersection_m",
}


def _meta_columns(meta: Sequence[Mapping[str, Any]], subsets: Sequence[str]) -> dict:
    columns: dict[str, list] = {
        name: [m[name] for m in meta] for name in ("route", "chapter", "frame", "time")
    }
    for name in subsets:
        columns[f"in_{name}"] = [name in m["subsets"] for m in meta]
    for source, name in DISTANCES.items():
        values = [m.get("distances_m", {}).get(source) for m in meta]
        columns[name] = [np.nan if v is None else float(v) for v in values]
    columns["speed_limit_kmh"] = [
        np.nan if m.get("speed_limit_kmh") is None else m["speed_limit_kmh"] for m in meta
    ]
    return columns


def _drivelet_columns(who: str, drivelet: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for i, h in enumerate(HORIZONS_S):
        out[f"{who}_steering_deg_{h}s"] = drivelet[:, i, 0]
        out[f"{who}_speed_kmh_{h}s"] = drivelet[:, i, 1]
    return out


def prediction_table(
    outputs: Iterable[Mapping[str, Any]], subsets: Sequence[str] = ("S", "A", "B", "C")
) -> pd.DataFrame:
    """The table of the batches' predictions: ``outputs`` are what the LightningModules'
    ``predict_step`` returns (``Trainer.predict``), one mapping per batch."""
    parts: list[pd.DataFrame] = []
    for out in outputs:
        columns = prediction_columns(
            out["meta"], np.asarray(out["human"]), np.asarray(out["drivelet"]), subsets
        )
        if out.get("attention") is not None:
            weights = np.asarray(out["attention"])  # step t
            for c, name in enumerate(CITYSCAPES_CLASSES[: weights.shape[1]]):
                columns[f"attention_{name.replace(' ', '_')}"] = weights[:, c]
        for name, speed in (out.get("speed_without") or {}).items():  # counterfactual probe
            columns[f"pred_speed_kmh_1s_without_{name}"] = np.asarray(speed)
        parts.append(pd.DataFrame(columns))
    return sorted_table(parts)


def prediction_columns(
    meta: Sequence[Mapping[str, Any]],
    human: np.ndarray,
    predicted: np.ndarray,
    subsets: Sequence[str] = ("S", "A", "B", "C"),
) -> dict[str, Any]:
    """The table's columns for a batch: where, subsets, distances, human and predicted
    drivelets ((B, 3, 2) arrays of steering deg and speed km/h at t+1, t+2, t+3 s)."""
    columns = _meta_columns(meta, subsets)
    columns.update(_drivelet_columns("human", human))
    columns.update(_drivelet_columns("pred", predicted))
    return columns


def sorted_table(parts: Sequence[pd.DataFrame]) -> pd.DataFrame:
    if not parts:
        raise ValueError("no samples to evaluate: the split is empty")
    table = pd.concat(parts, ignore_index=True)
    return table.sort_values(["route", "chapter", "frame"], ignore_index=True)
