"""Human drivelet clusters for the human-likeness score H (paper, section V-C).

A drivelet window is the (steering, speed) at t+1, t+2 and t+3 s of one sample: a 2 s
window sampled every second, the same drivelet the discriminator judges. Windows start
every second (evaluation samples one frame in ten). The human windows of the evaluation
split are clustered once into 50 clusters by k-means; the fitted centres are stored, so
that every model is scored against the same clusters. Steering and speed are standardised
with the training split's statistics first, so that neither signal dominates the distance.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.cluster import KMeans
from sklearn.metrics import pairwise_distances_argmin

from semdrive.contracts import DRIVELET_HORIZONS_S as HORIZONS_S
from semdrive.io import write_json


def drivelet_columns(who: str) -> list[str]:
    """The table columns of a drivelet, steering and speed per horizon, in that order."""
    return [f"{who}_{signal}_{h}s" for h in HORIZONS_S for signal in ("steering_deg", "speed_kmh")]


def drivelets(table: pd.DataFrame, who: str) -> np.ndarray:
    """(N, 3, 2) drivelets of ``who`` ("human" or "pred") from a predictions table."""
    return table[drivelet_columns(who)].to_numpy(dtype=np.float64).reshape(-1, 3, 2)


@dataclass
class DriveletClusters:
    """k-means centres over standardised, flattened drivelets (6 values each)."""

    centres: np.ndarray  # (n_clusters, 6), standardised units
    mean: np.ndarray  # (2,) steering (deg), speed (km/h)
    std: np.ndarray  # (2,)
    info: dict = field(default_factory=dict)

    @classmethod
    def fit(
        cls,
        human: np.ndarray,
        mean: np.ndarray,
        std: np.ndarray,
        n_clusters: int = 50,
        seed: int = 0,
        **info: object,
    ) -> DriveletClusters:
        """Fit on (N, 3, 2) human drivelets in real units; N must reach ``n_clusters``."""
        human = np.asarray(human, dtype=np.float64)
        finite = np.isfinite(human).all(axis=(1, 2))
        if finite.sum() < n_clusters:
            raise ValueError(
                f"{finite.sum()} finite human drivelets cannot make {n_clusters} clusters"
            )
        mean, std = np.asarray(mean, float), np.asarray(std, float)
        x = ((human[finite] - mean) / std).reshape(len(human[finite]), -1)
        kmeans = KMeans(n_clusters=n_clusters, n_init=10, random_state=seed).fit(x)
        info = {**info, "drivelets": int(finite.sum()), "skipped_not_finite": int((~finite).sum())}
        info.update(n_clusters=n_clusters, seed=seed, inertia=float(kmeans.inertia_))
        return cls(kmeans.cluster_centers_, mean, std, info)

    def assign(self, drivelets: np.ndarray) -> np.ndarray:
        """Nearest centre per (N, 3, 2) drivelet; -1 where the drivelet is not finite."""
        drivelets = np.asarray(drivelets, dtype=np.float64)
        x = ((drivelets - self.mean) / self.std).reshape(len(drivelets), -1)
        labels = np.full(len(x), -1, dtype=np.int64)
        finite = np.isfinite(x).all(axis=1)
        if finite.any():
            labels[finite] = pairwise_distances_argmin(x[finite], self.centres)
        return labels

    def save(self, path: Path | str) -> None:
        write_json(
            {
                "centres": self.centres.tolist(),
                "mean": self.mean.tolist(),
                "std": self.std.tolist(),
                "info": self.info,
            },
            path,
        )

    @classmethod
    def load(cls, path: Path | str) -> DriveletClusters:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: run `semdrive clusters` first")
        data = json.loads(path.read_text())
        return cls(
            np.asarray(data["centres"]), np.asarray(data["mean"]), np.asarray(data["std"]),
            data.get("info", {}),
        )  # fmt: skip
