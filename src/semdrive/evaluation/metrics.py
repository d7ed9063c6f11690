"""The paper's section V metrics over a table of predictions (one row per test sample).

The table is what :func:`semdrive.evaluation.predict.prediction_table` builds: the human's and
the model's (steering, speed) at t+1, t+2, t+3 s, the subsets each sample belongs to
(``in_S``, ``in_A`` ...), and the distances to the next traffic light, crosswalk and yield
sign. Everything here is a plain function of that table, so that a user can score
predictions of their own model the same way.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from sklearn.metrics import mean_squared_error

from semdrive.contracts import RATE_HZ
from semdrive.evaluation.drivelets import DriveletClusters, drivelets

KMH_PER_MPS = 3.6
#: The tolerance-band situations of the paper's Figure 5: within 80 m of the next ...
SITUATIONS = {
    "near_crosswalk": "distance_to_crosswalk_m",
    "near_traffic_light": "distance_to_traffic_light_m",
    "near_yield_sign": "distance_to_yield_sign_m",
}


def subset_names(table: pd.DataFrame) -> list[str]:
    """The subsets present in a predictions table (``in_<name>`` columns), S first."""
    names = [c[3:] for c in table.columns if c.startswith("in_")]
    return sorted(names, key=lambda n: (n != "S", n))


def accuracy(table: pd.DataFrame) -> dict[str, float]:
    """A_delta (degrees^2) and A_v ((km/h)^2): mean squared error at t+1 s."""
    if table.empty:
        return {"A_delta_deg2": float("nan"), "A_v_kmh2": float("nan"), "samples": 0}
    return {
        "A_delta_deg2": float(
            mean_squared_error(table["human_steering_deg_1s"], table["pred_steering_deg_1s"])
        ),
        "A_v_kmh2": float(
            mean_squared_error(table["human_speed_kmh_1s"], table["pred_speed_kmh_1s"])
        ),
        "samples": len(table),
    }


def human_likeness(table: pd.DataFrame, clusters: DriveletClusters) -> float:
    """H in percent, the paper's reading (section V-C): the human's window at t+1, t+2,
    t+3 s against the model's own t+1 s predictions made at t, t+1 and t+2 s, each from
    that step's observations; the share of windows whose two maneuvers fall in the same
    cluster. Windows need the samples 1 s and 2 s later of the same chapter; the others
    are left out (the last two seconds of each chapter)."""
    human, model = per_step_windows(table)
    return _same_cluster_percent(clusters, human, model)


def human_likeness_forecast(table: pd.DataFrame, clusters: DriveletClusters) -> float:
    """H in percent from the forecast: the model's t+1..t+3 s drivelet predicted at t alone
    against the human's drivelet of the same window (a second reading, beside
    :func:`human_likeness`)."""
    return _same_cluster_percent(clusters, drivelets(table, "human"), drivelets(table, "pred"))


def _same_cluster_percent(
    clusters: DriveletClusters, human: np.ndarray, model: np.ndarray
) -> float:
    if len(human) == 0:
        return float("nan")
    return float(100.0 * np.mean(clusters.assign(human) == clusters.assign(model)))


def per_step_windows(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 2) human and model windows for :func:`human_likeness`: per sample whose chapter
    holds the samples exactly 1 s and 2 s later (by frame), the human's drivelet and the
    model's t+1 s predictions of the three samples."""
    step = RATE_HZ  # frames per second: the 1 s between a window's steps
    keys = table.set_index(["route", "chapter", "frame"]).index
    position = pd.Series(np.arange(len(table)), index=keys)
    later = [
        position.reindex(pd.MultiIndex.from_arrays(
            [table["route"], table["chapter"], table["frame"] + k * step]
        )).to_numpy()
        for k in (1, 2)
    ]  # fmt: skip
    whole = np.isfinite(later[0]) & np.isfinite(later[1])
    rows = [np.flatnonzero(whole), *(index[whole].astype(np.int64) for index in later)]
    predicted = table[["pred_steering_deg_1s", "pred_speed_kmh_1s"]].to_numpy(np.float64)
    model = np.stack([predicted[r] for r in rows], axis=1)
    return drivelets(table, "human")[rows[0]], model


def tolerance_bands(
    table: pd.DataFrame,
    radius_m: float = 80.0,
    tolerance_kmh: float = 1.0 * KMH_PER_MPS,
    situations: Mapping[str, str] = SITUATIONS,
) -> dict[str, dict[str, float]]:
    """Per situation: the share (percent) of t+1 s speed predictions within
    ``tolerance_kmh`` of the human's, over the samples within ``radius_m`` of the feature."""
    out: dict[str, dict[str, float]] = {}
    error = (table["pred_speed_kmh_1s"] - table["human_speed_kmh_1s"]).abs()
    for name, column in situations.items():
        near = table[column].to_numpy(dtype=float) < radius_m  # NaN (none near) is False
        hits = error[near] <= tolerance_kmh
        out[name] = {
            "speed_within_1mps_percent": float(100.0 * hits.mean()) if near.any() else np.nan,
            "samples": int(near.sum()),
        }
    return out


def evaluation_metrics(
    table: pd.DataFrame,
    clusters: DriveletClusters | None,
    radius_m: float = 80.0,
    tolerance_kmh: float = 1.0 * KMH_PER_MPS,
    subsets: Sequence[str] | None = None,
) -> dict[str, dict[str, float]]:
    """All metrics as ``{subset or situation: {metric: value}}``; H (both readings) on S only,
    as in the paper's Table II."""
    out: dict[str, dict[str, float]] = {}
    for name in subsets or subset_names(table):
        rows = table[table[f"in_{name}"].astype(bool)]
        out[name] = accuracy(rows)
        if name == "S" and clusters is not None:
            out[name]["H_percent"] = human_likeness(rows, clusters)
            out[name]["H_forecast_percent"] = human_likeness_forecast(rows, clusters)
    out.update(tolerance_bands(table, radius_m, tolerance_kmh))
    return out


def flat_metrics(metrics: Mapping[str, Mapping[str, float]], prefix: str = "test") -> dict:
    """``{"S": {"A_v_kmh2": 5.0}}`` -> ``{"test/S/A_v_kmh2": 5.0}`` (MLflow keys), NaN dropped."""
    return {
        f"{prefix}/{group}/{name}": float(value)
        for group, values in metrics.items()
        for name, value in values.items()
        if value is not None and np.isfinite(value)
    }
