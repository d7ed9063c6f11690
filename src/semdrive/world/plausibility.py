"""Is the simulated world plausible? Figures measured against its ground truth.

Red-light crossings of the ego, speed per speed limit, the steering-wheel angle distribution,
GPS error, the share of rows in the evaluation subsets A, B and C of the design computed from
the ground-truth distances, and how humanly the ego drives, per map and driver profile:
lateral acceleration (speed² × |curvature| of the driven path), longitudinal acceleration and
deceleration, steering-wheel rate and turn episodes. The driving figures are checked against
human limits written in config (``conf/world_report.yaml``: ``human_limits``).

Definitions (in ``conf/world_report.yaml`` where they are choices):

- longitudinal acceleration: the change of the ground-truth speed over ``accel_window_s``
  (a centred difference; SUMO's 0.1 s speed steps are not what an accelerometer reads);
- steering-wheel rate: the change of the recorded ``canSteering`` over
  ``steering_rate_window_s`` (centred), so that the CAN noise does not dominate;
- a turn episode: a run of rows with |canSteering| above ``turn_steering_deg`` (gaps shorter
  than ``turn_merge_gap_s`` bridged); its duration, median speed, steering peak and tightest
  radius (1 / max |curvature|); "tight" turns have a radius below ``tight_turn_radius_m``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from semdrive.layout import DataLayout
from semdrive.recording.reader import read_recordings
from semdrive.recording.schema import is_recovery_route

PERCENTILES = (1, 5, 25, 50, 75, 95, 99)


@dataclass(frozen=True)
class DrivingDefinitions:
    accel_window_s: float = 0.6
    steering_rate_window_s: float = 0.4
    turn_steering_deg: float = 90.0
    turn_merge_gap_s: float = 0.3
    tight_turn_radius_m: float = 15.0


def _percentiles(values: pd.Series) -> dict[str, float]:
    values = values.dropna().to_numpy(dtype=float)
    if len(values) == 0:
        return {}
    return {f"p{p}": round(float(np.percentile(values, p)), 2) for p in PERCENTILES}


def subset_masks(truth: pd.DataFrame) -> dict[str, pd.Series]:
    """Subsets A, B, C of the design from ground-truth columns (NaN distance = none within
    250 m)."""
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


def _centred_rate(values: np.ndarray, time_s: np.ndarray, window_s: float) -> np.ndarray:
    """d(values)/dt as a centred difference over ``window_s`` within one chapter."""
    dt = float(np.median(np.diff(time_s))) if len(time_s) > 1 else 0.1
    half = max(1, round(0.5 * window_s / dt))
    if len(values) <= 2 * half:
        return np.full(len(values), np.nan)
    rate = np.full(len(values), np.nan)
    rate[half:-half] = (values[2 * half :] - values[: -2 * half]) / (
        time_s[2 * half :] - time_s[: -2 * half]
    )
    return rate


def _turn_episodes(chapter: pd.DataFrame, d: DrivingDefinitions) -> list[dict[str, float]]:
    steering = chapter["canSteering"].to_numpy(float)
    time_s = chapter["time"].to_numpy(float)
    turning = np.abs(steering) > d.turn_steering_deg
    idx = np.flatnonzero(turning)
    if len(idx) == 0:
        return []
    dt = float(np.median(np.diff(time_s))) if len(time_s) > 1 else 0.1
    breaks = np.flatnonzero(np.diff(time_s[idx]) > d.turn_merge_gap_s + dt / 2) + 1
    episodes = []
    speed_kmh = chapter["speed_mps"].to_numpy(float) * 3.6
    curvature = np.abs(chapter["curvature_1pm"].to_numpy(float))
    for run in np.split(idx, breaks):
        rows = slice(run[0], run[-1] + 1)
        episodes.append(
            {
                "duration_s": float(time_s[run[-1]] - time_s[run[0]] + dt),
                "speed_kmh": float(np.median(speed_kmh[rows])),
                "peak_deg": float(np.max(np.abs(steering[rows]))),
                "radius_m": float(1.0 / max(curvature[rows].max(), 1e-6)),
            }
        )
    return episodes


def driving_figures(rows: pd.DataFrame, d: DrivingDefinitions) -> dict[str, Any]:
    """Human-driving figures of some rows (one or more whole chapters, with the driving
    columns added by :func:`_with_driving_columns`)."""
    lateral = rows["lateral_accel_mps2"].dropna()
    accel = rows["accel_mps2"].dropna()
    rate = rows["steering_rate_degps"].abs().dropna()
    episodes = [e for _, ch in rows.groupby(["route", "chapter"]) for e in _turn_episodes(ch, d)]
    tight = [e for e in episodes if e["radius_m"] < d.tight_turn_radius_m]
    median = lambda key, eps: round(float(np.median([e[key] for e in eps])), 2) if eps else None  # noqa: E731
    return {
        "rows": len(rows),
        "lateral_accel_mps2": {
            "p50": round(float(lateral.quantile(0.5)), 2),
            "p95": round(float(lateral.quantile(0.95)), 2),
            "p99": round(float(lateral.quantile(0.99)), 2),
            "max": round(float(lateral.max()), 2),
            "share_above_3": round(float((lateral > 3.0).mean()), 4),
        },
        "accel_p99_mps2": round(float(accel.quantile(0.99)), 2),
        "decel_p99_mps2": round(float((-accel).quantile(0.99)), 2),
        "steering_deg_std": round(float(rows["canSteering"].std()), 1),
        "steering_rate_p99_degps": round(float(rate.quantile(0.99)), 1),
        "turns": {
            "count": len(episodes),
            "median_duration_s": median("duration_s", episodes),
            "median_speed_kmh": median("speed_kmh", episodes),
            "median_peak_deg": median("peak_deg", episodes),
            "tight_count": len(tight),
            "tight_median_speed_kmh": median("speed_kmh", tight),
        },
    }


def _with_driving_columns(table: pd.DataFrame, d: DrivingDefinitions) -> pd.DataFrame:
    table = table.copy()
    table["lateral_accel_mps2"] = table["speed_mps"] ** 2 * table["curvature_1pm"].abs()
    table["accel_mps2"] = np.nan
    table["steering_rate_degps"] = np.nan
    for _, idx in table.groupby(["route", "chapter"]).groups.items():
        ch = table.loc[idx]
        t = ch["time"].to_numpy(float)
        table.loc[idx, "accel_mps2"] = _centred_rate(
            ch["speed_mps"].to_numpy(float), t, d.accel_window_s
        )
        table.loc[idx, "steering_rate_degps"] = _centred_rate(
            ch["canSteering"].to_numpy(float), t, d.steering_rate_window_s
        )
    return table


# (check, keys of the figure in driving_figures, limit key, whether the limit is a minimum)
_CHECKS = (
    ("lateral_accel_p99_mps2", ("lateral_accel_mps2", "p99"), "lateral_accel_p99_mps2", False),
    ("lateral_accel_max_mps2", ("lateral_accel_mps2", "max"), "lateral_accel_max_mps2", False),
    ("decel_p99_mps2", ("decel_p99_mps2",), "decel_p99_mps2", False),
)
_MAP_CHECKS = (
    ("turn_median_duration_s", ("turns", "median_duration_s"), "turn_median_duration_min_s", True),
    (
        "tight_turn_median_speed_kmh",
        ("turns", "tight_median_speed_kmh"),
        "tight_turn_median_speed_max_kmh",
        False,
    ),
)


def _check(
    name: str, scope: str, value: Any, low: float | None, high: float | None
) -> dict[str, Any]:
    ok = value is not None and (low is None or value >= low) and (high is None or value <= high)
    return {"check": name, "scope": scope, "value": value, "min": low, "max": high, "pass": ok}


def human_checks(
    driving: Mapping[str, Mapping[str, Any]], red_lights: int, limits: Mapping[str, Any]
) -> list[dict[str, Any]]:
    """Pass/fail of every figure that ``limits`` (``human_limits`` of the config) bounds:
    accelerations per map and per map/profile, turns per map (a map without tight turns has
    no tight-turn check), the steering spread and red lights over the whole world."""
    checks = [_check("red_light_crossings", "all", red_lights, None, limits["red_light_crossings"])]
    for scope, figures in driving.items():
        per_map = "/" not in scope and scope != "all"
        for name, keys, limit, is_min in _CHECKS + (_MAP_CHECKS if per_map else ()):
            value: Any = figures
            for key in keys:
                value = value[key]
            if name.startswith("tight_") and not figures["turns"]["tight_count"]:
                continue
            bound = float(limits[limit])
            checks.append(
                _check(name, scope, value, bound if is_min else None, None if is_min else bound)
            )
    low, high = (float(v) for v in limits["steering_std_deg"])
    checks.append(_check("steering_std_deg", "all", driving["all"]["steering_deg_std"], low, high))
    return checks


def plausibility_report(
    out_dir: Path | str,
    limits: Mapping[str, Any] | None = None,
    definitions: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The world's figures; with ``limits`` (``human_limits``) also the pass/fail checks."""
    out_dir = Path(out_dir)
    d = DrivingDefinitions(**dict(definitions or {}))
    summary = json.loads((out_dir / "simulate_summary.json").read_text())
    recordings = DataLayout(out_dir).recordings
    table, read = read_recordings(recordings, with_ground_truth=True)
    table = table[~table["route"].map(is_recovery_route)]  # the human's driving only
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
    routes_map = {r["route"]: r["map"] for r in summary["routes"]}
    table = _with_driving_columns(table.assign(map=table["route"].map(routes_map)), d)
    driving = {"all": driving_figures(table, d)}
    for map_name, by_map in table.groupby("map"):
        driving[str(map_name)] = driving_figures(by_map, d)
        for profile, rows in by_map.groupby("driver_profile"):
            driving[f"{map_name}/{profile}"] = driving_figures(rows, d)
    report = {
        "world": summary["world"],
        "routes": len(summary["routes"]),
        "maps": sorted({r["map"] for r in summary["routes"]}),
        "hours": round(summary["hours"], 3),
        "frames": summary["frames"],
        "wall_s": round(summary["wall_s"], 1),
        "disk_mb": round(_disk_size_mb(recordings), 1),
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
        "driving": driving,
    }
    if limits is not None:
        checks = human_checks(driving, report["red_light_crossings"], limits)
        report["human_checks"] = checks
        report["human_checks_passed"] = all(c["pass"] for c in checks)
    return report
