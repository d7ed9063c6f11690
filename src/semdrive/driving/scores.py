"""Scores of closed-loop drives, from the harness's step log and event log.

The driving score follows the CARLA leaderboard: route completion times a penalty factor per
infraction (``penalty ** count``). Autonomy follows NVIDIA's PilotNet paper: every
intervention costs ``intervention_penalty_s`` of the elapsed time. Comfort is measured by the
95th percentiles of jerk and lateral acceleration, and the speed relative to the human's.

steps: route, chapter, time_s, x_m, y_m, heading_rad, speed_mps, accel_mps2, curvature_1pm,
route_progress_m, route_length_m, lane_offset_m, speed_limit_kmh, off_road, human_speed_kmh.
events: route, chapter, time_s, x_m, y_m, kind, detail.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd

EVENT_KINDS = (
    "collision_vehicle",
    "collision_pedestrian",
    "red_light",
    "lane_departure",
    "off_road",
    "intervention",
    "ego_removed",  # SUMO removed the ego (it left its route and reached the end of an edge)
)
# metric name of each event count
COUNT_KEYS = {
    "collision_vehicle": "collisions_vehicle",
    "collision_pedestrian": "collisions_pedestrian",
    "red_light": "red_lights",
    "lane_departure": "lane_departures",
    "off_road": "off_road_episodes",
    "intervention": "interventions",
    "ego_removed": "ego_removals",
}
INFRACTION_KINDS = tuple(k for k in EVENT_KINDS if k not in ("intervention", "ego_removed"))
MOVING_MPS = 1.0  # speeding is measured over the time the car moves faster than this

_PENALTIES = MappingProxyType(
    {
        "collision_pedestrian": 0.5,
        "collision_vehicle": 0.6,
        "red_light": 0.7,
        "off_road": 0.8,
        "lane_departure": 1.0,
        "intervention": 1.0,
        "ego_removed": 1.0,
    }
)


@dataclass(frozen=True)
class ScoreConfig:
    """Penalties of the scores (CARLA leaderboard infraction factors; PilotNet's 6 s per
    intervention) and the tolerance above the speed limit before a step counts as speeding."""

    intervention_penalty_s: float = 6.0
    penalties: Mapping[str, float] = field(default_factory=lambda: dict(_PENALTIES))
    speeding_tolerance_kmh: float = 5.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> ScoreConfig:
        """From a config mapping (None: defaults); ``penalties`` overrides single factors."""
        cfg = dict(cfg or {})
        unknown = set(cfg) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"scores: unknown keys {sorted(unknown)}")
        penalties = {
            **_PENALTIES,
            **{k: float(v) for k, v in dict(cfg.pop("penalties", None) or {}).items()},
        }
        unknown_kinds = set(penalties) - set(EVENT_KINDS)
        if unknown_kinds:
            raise ValueError(f"scores.penalties: unknown event kinds {sorted(unknown_kinds)}")
        return cls(penalties=penalties, **{k: float(v) for k, v in cfg.items()})


def _event_counts(events: pd.DataFrame) -> dict[str, int]:
    kinds = events["kind"].astype(str)
    unknown = set(kinds) - set(EVENT_KINDS)
    if unknown:
        raise ValueError(f"unknown event kinds {sorted(unknown)}")
    counts = kinds.value_counts()
    return {kind: int(counts.get(kind, 0)) for kind in EVENT_KINDS}


@dataclass
class _Samples:
    """Per-step quantities of one chapter that the pooled totals need too."""

    elapsed_s: float
    distance_m: float
    off_road_s: float
    moving: np.ndarray
    speeding: np.ndarray
    jerk_mps3: np.ndarray
    lateral_mps2: np.ndarray
    speed_kmh: np.ndarray
    human_kmh: np.ndarray


def _samples(steps: pd.DataFrame, cfg: ScoreConfig) -> _Samples:
    steps = steps.sort_values("time_s")
    time_s = steps["time_s"].to_numpy(float)
    speed_mps = steps["speed_mps"].to_numpy(float)
    dt_s = np.diff(time_s)
    off_road = steps["off_road"].to_numpy(bool)
    limit_kmh = steps["speed_limit_kmh"].to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        jerk = np.abs(np.diff(steps["accel_mps2"].to_numpy(float)) / dt_s)
    return _Samples(
        elapsed_s=float(time_s[-1] - time_s[0]) if len(time_s) else 0.0,
        distance_m=float(np.trapezoid(speed_mps, time_s)) if len(time_s) > 1 else 0.0,
        off_road_s=float(dt_s[off_road[:-1]].sum()),  # a step's state holds until the next
        moving=speed_mps > MOVING_MPS,
        speeding=speed_mps * 3.6 > limit_kmh + cfg.speeding_tolerance_kmh,  # NaN limit: False
        jerk_mps3=jerk[np.isfinite(jerk)],
        lateral_mps2=np.abs(speed_mps**2 * steps["curvature_1pm"].to_numpy(float)),
        speed_kmh=speed_mps * 3.6,
        human_kmh=steps["human_speed_kmh"].to_numpy(float),
    )


def _p95(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.percentile(values, 95)) if values.size else 0.0


def _mean(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _metrics(samples: list[_Samples], counts: dict[str, int], cfg: ScoreConfig) -> dict[str, float]:
    """Everything but completion and driving score, over the pooled samples of chapters."""
    elapsed_s = sum(s.elapsed_s for s in samples)
    distance_m = sum(s.distance_m for s in samples)
    moving = np.concatenate([s.moving for s in samples])
    speeding = np.concatenate([s.speeding for s in samples])
    mean_kmh = _mean(np.concatenate([s.speed_kmh for s in samples]))
    human_kmh = _mean(np.concatenate([s.human_kmh for s in samples]))
    interventions = counts["intervention"]
    autonomy = (
        1.0 - interventions * cfg.intervention_penalty_s / elapsed_s if elapsed_s > 0 else 0.0
    )
    infractions = sum(counts[k] for k in INFRACTION_KINDS)
    out: dict[str, float] = {
        "elapsed_s": elapsed_s,
        "distance_m": distance_m,
        **{COUNT_KEYS[kind]: counts[kind] for kind in EVENT_KINDS},
        "off_road_s": sum(s.off_road_s for s in samples),
        "speeding_pct": float(100.0 * (speeding & moving).sum() / moving.sum())
        if moving.any()
        else 0.0,
        "jerk_p95_mps3": _p95(np.concatenate([s.jerk_mps3 for s in samples])),
        "lateral_accel_p95_mps2": _p95(np.concatenate([s.lateral_mps2 for s in samples])),
        "mean_speed_kmh": mean_kmh,
        "human_mean_speed_kmh": human_kmh,
        "speed_ratio": mean_kmh / human_kmh if human_kmh > 0 else float("nan"),
        "autonomy_pct": float(np.clip(autonomy * 100.0, 0.0, 100.0)),
        "infractions_per_km": infractions / (distance_m / 1000.0)
        if distance_m > 0
        else float("nan"),
    }
    return out


def _of_chapter(events: pd.DataFrame, route: Any, chapter: Any) -> pd.DataFrame:
    return events[(events["route"] == route) & (events["chapter"] == chapter)]


def chapter_metrics(
    steps: pd.DataFrame, events: pd.DataFrame, cfg: ScoreConfig
) -> dict[str, float]:
    """Metrics of ONE chapter (events of other chapters in ``events`` are ignored).

    route_completion_pct: 100 * furthest progress / route length (at most 100);
    driving_score: completion * product of ``penalties[kind] ** count``;
    infractions_per_km: all events but interventions per driven kilometre (NaN: no distance).
    NaN also marks a mean of no human speeds."""
    if steps.empty:
        raise ValueError("no steps")
    if steps[["route", "chapter"]].drop_duplicates().shape[0] != 1:
        raise ValueError("chapter_metrics takes the steps of exactly one chapter")
    route, chapter = steps["route"].iloc[0], steps["chapter"].iloc[0]
    counts = _event_counts(_of_chapter(events, route, chapter))
    length_m = float(steps["route_length_m"].max())
    progress_m = float(steps["route_progress_m"].max())
    completion = min(100.0, 100.0 * progress_m / length_m) if length_m > 0 else 0.0
    penalty = float(np.prod([cfg.penalties[k] ** n for k, n in counts.items()]))
    return {
        "route_completion_pct": completion,
        **_metrics([_samples(steps, cfg)], counts, cfg),
        "driving_score": completion * penalty,
    }


def total_metrics(steps: pd.DataFrame, events: pd.DataFrame, cfg: ScoreConfig) -> dict[str, Any]:
    """{"chapters": {"<route>:<chapter>": chapter_metrics}, "total": the same keys over all
    chapters}: counts, times and distance summed, autonomy and rates from the sums,
    percentiles and shares over all steps pooled, completion and driving score the plain mean
    over chapters (as the CARLA leaderboard averages its routes)."""
    chapters: dict[str, dict[str, float]] = {}
    samples: list[_Samples] = []
    for (route, chapter), chapter_steps in steps.groupby(["route", "chapter"], sort=True):
        chapters[f"{route}:{chapter}"] = chapter_metrics(chapter_steps, events, cfg)
        samples.append(_samples(chapter_steps, cfg))
    if not chapters:
        raise ValueError("no steps")
    driven = set(zip(steps["route"], steps["chapter"], strict=True))
    of_driven = [key in driven for key in zip(events["route"], events["chapter"], strict=True)]
    counts = _event_counts(events[np.asarray(of_driven, dtype=bool)])
    total = {
        "route_completion_pct": float(
            np.mean([c["route_completion_pct"] for c in chapters.values()])
        ),
        **_metrics(samples, counts, cfg),
        "driving_score": float(np.mean([c["driving_score"] for c in chapters.values()])),
    }
    return {"chapters": chapters, "total": total}
