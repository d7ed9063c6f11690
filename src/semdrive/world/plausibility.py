"""Is the simulated world plausible? Figures measured against its ground truth.

Red-light crossings of the ego, speed per speed limit, the steering-wheel
angle distribution, GPS error, and the share of rows in the evaluation
subsets A, B and C of DESIGN.md computed from the ground-truth distances.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from semdrive.recording.reader import read_recordings

PERCENTILES = (1, 5, 25, 50, 75, 95, 99)


def _percentiles(values: pd.Series) -> dict[str, float]:
    values = values.dropna().to_numpy(dtype=float)
    if len(values) == 0:
        return {}
    return {f"p{p}": round(float(np.percentile(values, p)), 2) for p in PERCENTILES}


def subset_masks(truth: pd.DataFrame) -> dict[str, pd.Series]:
    """Subsets A, B, C of DESIGN.md from ground-truth columns (NaN distance = none within 250 m)."""
    limit = truth["speed_limit_kmh"]
    near = lambda column, m: truth[column].lt(m)  # noqa: E731  (NaN compares False)
    intersection = truth["distance_to_intersection_m"]
    return {
        "A": (near("distance_to_traffic_light_m", 40) | near("distance_to_crossing_m", 40))
        & limit.le(50),
        "B": truth["curvature_1pm"].abs().gt(0.01)
        & limit.eq(80)
        & (intersection.gt(100) | intersection.isna()),
        "C": near("distance_to_intersection_m", 20),
    }


def _disk_size_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6


def plausibility_report(out_dir: Path | str) -> dict[str, Any]:
    out_dir = Path(out_dir)
    summary = json.loads((out_dir / "simulate_summary.json").read_text())
    table, read = read_recordings(out_dir / "recordings", with_ground_truth=True)
    speed_by_limit = {}
    for limit, rows in table.groupby("speed_limit_kmh"):
        moving = rows["canSpeed"][rows["canSpeed"] > 1.0]
        speed_by_limit[str(int(limit))] = {
            "rows": len(rows),
            "share_stopped": round(float((rows["canSpeed"] <= 1.0).mean()), 3),
            "moving_kmh": _percentiles(moving),
            "share_over_limit_10pct": round(float((rows["canSpeed"] > 1.1 * limit).mean()), 4),
        }
    fixes = table[table["gps_new_fix"].astype(bool)]
    masks = subset_masks(table)
    report = {
        "world": summary["world"],
        "routes": len(summary["routes"]),
        "maps": sorted({r["map"] for r in summary["routes"]}),
        "hours": round(summary["hours"], 3),
        "frames": summary["frames"],
        "wall_s": round(summary["wall_s"], 1),
        "disk_mb": round(_disk_size_mb(out_dir / "recordings"), 1),
        "red_light_crossings": int(summary["red_light_crossings"]),
        "reader": read.summary(),
        "speed_kmh_by_limit": speed_by_limit,
        "steering_deg": _percentiles(table["canSteering"])
        | {"std": round(float(table["canSteering"].std()), 2)},
        "gps_error_m_at_fix": _percentiles(fixes["gps_error_m"]),
        "gps_error_m_held_10hz": _percentiles(table["gps_error_m"]),
        "gps_outlier_share": round(float(fixes["gps_outlier"].astype(bool).mean()), 4),
        "subset_share": {k: round(float(m.mean()), 4) for k, m in masks.items()},
        "driver_profiles": table["driver_profile"].value_counts().to_dict(),
    }
    return report
