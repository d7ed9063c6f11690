"""Scores of closed-loop drives, from the harness's step log and event log.

The route completion and the driving score follow the CARLA leaderboard: completion is the
share of the route driven before the first intervention (the safety driver's first take-over
ends the route as CARLA's route deviation does; the progress made after resets is reported
beside it), and the driving score is that completion times a penalty factor per infraction
and per intervention (``penalty ** count``). Autonomy follows NVIDIA's PilotNet paper: every
intervention costs ``intervention_penalty_s`` of the elapsed time, and so does every second
the car stood with nothing to wait for (idle). PilotNet's own lane-centre rule (a take-over
whenever the car is more than ``lane_centre_m`` off the lane centre) is scored beside it, on
the same drive, as ``autonomy_lane_centre_pct``. Comfort is measured by the 95th percentiles
of jerk and lateral acceleration (the steps of a reset left out), and the speed relative to
the human's at the same places.

steps: route, chapter, time_s, x_m, y_m, heading_rad, speed_mps, accel_mps2, curvature_1pm,
route_progress_m, route_length_m, lane_offset_m, speed_limit_kmh, off_road, human_speed_kmh;
optional: human_speed_here_kmh (the human's speed where the car is; default the human's at the
same time), idle (standing without an excuse), reset (the step's state is a reset's).
events: route, chapter, time_s, x_m, y_m, kind, detail.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd

from semdrive.config import known_values

EVENT_KINDS = (
    "collision_vehicle",
    "collision_pedestrian",
    "red_light",
    "lane_departure",
    "off_road",
    "off_route",  # left the route's lanes (a wrong turn, the other carriageway)
    "intervention",
    "ego_removed",  # SUMO removed the ego (it left its route and reached the end of an edge)
    "sumo_collision_report",  # SUMO's lane-based collision report: a diagnostic, not counted
)
# metric name of each event count
COUNT_KEYS = {
    "collision_vehicle": "collisions_vehicle",
    "collision_pedestrian": "collisions_pedestrian",
    "red_light": "red_lights",
    "lane_departure": "lane_departures",
    "off_road": "off_road_episodes",
    "off_route": "off_route_episodes",
    "intervention": "interventions",
    "ego_removed": "ego_removals",
    "sumo_collision_report": "sumo_collision_reports",
}
NOT_INFRACTIONS = ("intervention", "ego_removed", "sumo_collision_report")
INFRACTION_KINDS = tuple(k for k in EVENT_KINDS if k not in NOT_INFRACTIONS)
MOVING_MPS = 1.0  # speeding is measured over the time the car moves faster than this

_PENALTIES = MappingProxyType(
    {
        "collision_pedestrian": 0.5,
        "collision_vehicle": 0.6,
        "red_light": 0.7,
        "off_road": 0.8,
        "off_route": 0.8,
        "lane_departure": 1.0,
        "intervention": 0.9,
        "ego_removed": 1.0,
        "sumo_collision_report": 1.0,
    }
)


@dataclass(frozen=True)
class ScoreConfig:
    """Penalties of the scores (CARLA leaderboard infraction factors; PilotNet's 6 s per
    intervention and its 1 m lane-centre rule) and the tolerance above the speed limit before
    a step counts as speeding."""

    intervention_penalty_s: float = 6.0
    penalties: Mapping[str, float] = field(default_factory=lambda: dict(_PENALTIES))
    speeding_tolerance_kmh: float = 5.0
    lane_centre_m: float = 1.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> ScoreConfig:
        """From a config mapping (None: defaults); ``penalties`` overrides single factors."""
        cfg = known_values(cls, cfg, "drive.score")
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
    idle_s: float
    lane_centre_departures: int
    moving: np.ndarray
    speeding: np.ndarray
    jerk_mps3: np.ndarray
    lateral_mps2: np.ndarray
    speed_kmh: np.ndarray
    human_kmh: np.ndarray


def _flag(steps: pd.DataFrame, column: str) -> np.ndarray:
    """A boolean step column, all False where the log has none."""
    if column not in steps:
        return np.zeros(len(steps), dtype=bool)
    return steps[column].fillna(False).to_numpy(bool)


def _samples(steps: pd.DataFrame, cfg: ScoreConfig) -> _Samples:
    steps = steps.sort_values("time_s")
    time_s = steps["time_s"].to_numpy(float)
    speed_mps = steps["speed_mps"].to_numpy(float)
    dt_s = np.diff(time_s)
    off_road = steps["off_road"].to_numpy(bool)
    idle = _flag(steps, "idle")
    reset = _flag(steps, "reset")
    limit_kmh = steps["speed_limit_kmh"].to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        jerk = np.abs(np.diff(steps["accel_mps2"].to_numpy(float)) / dt_s)
    jerk = jerk[~(reset[1:] | reset[:-1])]  # a reset's jump is not the driver's
    lateral = np.abs(speed_mps**2 * steps["curvature_1pm"].to_numpy(float))[~reset]
    # PilotNet's rule: each time the car gets more than lane_centre_m off the lane centre
    beyond = steps["lane_offset_m"].to_numpy(float) > cfg.lane_centre_m
    departures = int((beyond & ~np.r_[False, beyond[:-1]] & ~reset).sum())
    here = "human_speed_here_kmh" if "human_speed_here_kmh" in steps else "human_speed_kmh"
    return _Samples(
        elapsed_s=float(time_s[-1] - time_s[0]) if len(time_s) else 0.0,
        distance_m=float(np.trapezoid(speed_mps, time_s)) if len(time_s) > 1 else 0.0,
        off_road_s=float(dt_s[off_road[:-1]].sum()),  # a step's state holds until the next
        idle_s=float(dt_s[idle[:-1]].sum()),
        lane_centre_departures=departures,
        moving=speed_mps > MOVING_MPS,
        speeding=speed_mps * 3.6 > limit_kmh + cfg.speeding_tolerance_kmh,  # NaN limit: False
        jerk_mps3=jerk[np.isfinite(jerk)],
        lateral_mps2=lateral,
        speed_kmh=speed_mps * 3.6,
        human_kmh=steps[here].to_numpy(float),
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
    speed_kmh = np.concatenate([s.speed_kmh for s in samples])
    human_kmh = np.concatenate([s.human_kmh for s in samples])
    both = np.isfinite(speed_kmh) & np.isfinite(human_kmh)  # the same places
    mean_kmh, human_mean_kmh = _mean(speed_kmh), _mean(human_kmh[both])
    interventions = counts["intervention"]
    idle_s = sum(s.idle_s for s in samples)
    lane_centre = sum(s.lane_centre_departures for s in samples)

    def autonomy(takeovers: int) -> float:
        """PilotNet's autonomy (%): each take-over costs its penalty, idle time counts whole."""
        if elapsed_s <= 0:
            return 0.0
        lost_s = takeovers * cfg.intervention_penalty_s + idle_s
        return float(np.clip(100.0 * (1.0 - lost_s / elapsed_s), 0.0, 100.0))

    infractions = sum(counts[k] for k in INFRACTION_KINDS)
    km = distance_m / 1000.0
    out: dict[str, float] = {
        "elapsed_s": elapsed_s,
        "distance_m": distance_m,
        **{COUNT_KEYS[kind]: counts[kind] for kind in EVENT_KINDS},
        "off_road_s": sum(s.off_road_s for s in samples),
        "idle_s": idle_s,
        "lane_centre_departures": lane_centre,
        "speeding_pct": float(100.0 * (speeding & moving).sum() / moving.sum())
        if moving.any()
        else 0.0,
        "jerk_p95_mps3": _p95(np.concatenate([s.jerk_mps3 for s in samples])),
        "lateral_accel_p95_mps2": _p95(np.concatenate([s.lateral_mps2 for s in samples])),
        "mean_speed_kmh": mean_kmh,
        "human_mean_speed_kmh": human_mean_kmh,
        "speed_ratio": _mean(speed_kmh[both]) / human_mean_kmh
        if human_mean_kmh > 0
        else float("nan"),
        "autonomy_pct": autonomy(interventions),
        "autonomy_lane_centre_pct": autonomy(lane_centre),
        "infractions_per_km": infractions / km if km > 0 else float("nan"),
        "interventions_per_km": interventions / km if km > 0 else float("nan"),
    }
    return out


def _of_chapter(events: pd.DataFrame, route: Any, chapter: Any) -> pd.DataFrame:
    return events[(events["route"] == route) & (events["chapter"] == chapter)]


def chapter_metrics(
    steps: pd.DataFrame, events: pd.DataFrame, cfg: ScoreConfig
) -> dict[str, float]:
    """Metrics of ONE chapter (events of other chapters in ``events`` are ignored).

    route_completion_pct: 100 * furthest progress before the first intervention / route
    length (at most 100); progress_with_resets_pct: the same over the whole drive;
    driving_score: completion * product of ``penalties[kind] ** count``;
    infractions_per_km: the infractions (not interventions, not diagnostics) per driven
    kilometre (NaN: no distance). NaN also marks a mean of no human speeds."""
    if steps.empty:
        raise ValueError("no steps")
    if steps[["route", "chapter"]].drop_duplicates().shape[0] != 1:
        raise ValueError("chapter_metrics takes the steps of exactly one chapter")
    route, chapter = steps["route"].iloc[0], steps["chapter"].iloc[0]
    own = _of_chapter(events, route, chapter)
    counts = _event_counts(own)
    length_m = float(steps["route_length_m"].max())
    takeovers = own.loc[own["kind"] == "intervention", "time_s"]
    before = steps if takeovers.empty else steps[steps["time_s"] <= takeovers.min()]

    def share_pct(progress_m: pd.Series) -> float:
        if length_m <= 0 or progress_m.empty:
            return 0.0
        return min(100.0, 100.0 * float(progress_m.max()) / length_m)

    completion = share_pct(before["route_progress_m"])
    penalty = float(np.prod([cfg.penalties[k] ** n for k, n in counts.items()]))
    return {
        "route_completion_pct": completion,
        "progress_with_resets_pct": share_pct(steps["route_progress_m"]),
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
        **{
            key: float(np.mean([c[key] for c in chapters.values()]))
            for key in ("route_completion_pct", "progress_with_resets_pct")
        },
        **_metrics(samples, counts, cfg),
        "driving_score": float(np.mean([c["driving_score"] for c in chapters.values()])),
    }
    return {"chapters": chapters, "total": total}
