"""The report's closed-loop part: how each model (and the human and SUMO reference drivers)
drove the test chapters in the simulator, and whether Table II's open-loop accuracy predicts
it.

It reads the ``semdrive drive`` stage's folders ``<data_dir>/drive/<driver>/`` (``metrics.json``,
``steps.parquet``, ``events.parquet``, optionally ``drive.mp4``) and writes, next to
``results.md``: ``closed_loop.csv`` and ``closed_loop.md`` (the table, the Spearman rank
correlation of open-loop A_δ / A_v with closed-loop autonomy and driving score across the
models, the most common failure), ``closed_loop_chapter.png`` (all drivers on one chapter) and
a copy of one model's ``drive.mp4``. A world without drives gets none of these files.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.stats import permutation_test, rankdata, spearmanr
from scipy.stats import t as t_dist

from semdrive.driving.pictures import plot_chapters_grid
from semdrive.driving.scores import EVENT_KINDS
from semdrive.io import atomic_path, write_csv

log = logging.getLogger(__name__)

#: The drive stage's per-chapter and total metrics, in metrics.json.
METRICS = (
    "route_completion_pct", "progress_with_resets_pct", "elapsed_s", "distance_m",
    "collisions_vehicle", "collisions_pedestrian", "sumo_collision_reports", "red_lights",
    "lane_departures", "off_route_episodes", "off_road_s", "idle_s", "speeding_pct",
    "jerk_p95_mps3", "lateral_accel_p95_mps2", "mean_speed_kmh", "human_mean_speed_kmh",
    "speed_ratio", "interventions", "interventions_per_km", "autonomy_pct",
    "autonomy_lane_centre_pct", "driving_score", "infractions_per_km",
)  # fmt: skip
#: Metrics given with the 95 % confidence half-width of their mean over the chapters.
SPREAD_METRICS = ("route_completion_pct", "autonomy_pct", "driving_score")
#: The closed-loop table's columns after ``Driver``: (header, metric).
TABLE_COLUMNS = (
    ("Completion %", "route_completion_pct"), ("Completion CI ±", "route_completion_pct_ci"),
    ("Progress with resets %", "progress_with_resets_pct"),
    ("Autonomy %", "autonomy_pct"), ("Autonomy CI ±", "autonomy_pct_ci"),
    ("Autonomy, 1 m lane rule %", "autonomy_lane_centre_pct"),
    ("Driving score", "driving_score"), ("Score CI ±", "driving_score_ci"),
    ("Interventions / km", "interventions_per_km"), ("Idle s", "idle_s"),
    ("Collisions veh", "collisions_vehicle"), ("Collisions ped", "collisions_pedestrian"),
    ("SUMO contact reports", "sumo_collision_reports"), ("Red lights", "red_lights"),
    ("Lane departures", "lane_departures"), ("Off-route", "off_route_episodes"),
    ("Off-road s", "off_road_s"), ("Speeding %", "speeding_pct"),
    ("Jerk p95 m/s³", "jerk_p95_mps3"), ("Lat. acc. p95 m/s²", "lateral_accel_p95_mps2"),
    ("Speed / human", "speed_ratio"),
    ("Chapters retried", "chapters_retried"), ("Chapters failed", "chapters_failed"),
)  # fmt: skip
#: What the drive stage's metrics.json says of the stage (beside the scores' ``total``).
STAGE_METRICS = ("chapters_retried", "chapters_failed", "max_chapter_s")
COUNT_COLUMNS = (
    "Collisions veh", "Collisions ped", "SUMO contact reports", "Red lights",
    "Lane departures", "Off-route", "Chapters retried", "Chapters failed",
)  # fmt: skip
REFERENCE_ORDER = ("human", "sumo", "expert")
TRIVIAL_ORDER = ("stand_still", "constant", "blind_replay")
#: Table II's open-loop columns (report.METRIC_COLUMNS' headers on the whole test set S).
OPEN_LOOP_COLUMNS = {"A_delta": "S A_δ ↓", "A_v": "S A_v ↓"}
CLOSED_LOOP_METRICS = ("autonomy_pct", "driving_score")
VIDEO_NAMES = ("drive.mp4", "drive.avi")  # .avi: DriveVideo's fallback without mp4v


def read_drives(drive_dir: Path) -> pd.DataFrame:
    """One row per driver folder with a ``metrics.json``: driver, kind, experiment, seed and
    the ``total`` metrics (NaN where a metric is missing). Folders without one (a drive still
    running or killed) are skipped and counted in the log."""
    rows, skipped = [], 0
    for folder in sorted(p for p in Path(drive_dir).iterdir() if p.is_dir()):
        path = folder / "metrics.json"
        if not path.is_file():
            skipped += 1
            continue
        metrics = json.loads(path.read_text())
        total = metrics.get("total", {})
        row = {
            "driver": str(metrics.get("driver") or folder.name),
            "kind": metrics.get("kind", "model"),
            "experiment": metrics.get("experiment"),
            "seed": metrics.get("seed"),
            "folder": str(folder),
        }
        row.update({m: total.get(m, math.nan) for m in METRICS})
        row.update({m: metrics.get(m, math.nan) for m in STAGE_METRICS})
        chapters = list(metrics.get("chapters", {}).values())
        row.update({f"{m}_ci": _ci_half_width([c.get(m) for c in chapters])
                    for m in SPREAD_METRICS})  # fmt: skip
        rows.append(row)
    log.info("closed loop: %d drives in %s, %d folders without metrics.json skipped",
             len(rows), drive_dir, skipped)  # fmt: skip
    spreads = [f"{m}_ci" for m in SPREAD_METRICS]
    numbers = [*METRICS, *STAGE_METRICS, *spreads]
    columns = ["driver", "kind", "experiment", "seed", "folder", *numbers]
    frame = pd.DataFrame(rows, columns=columns)
    return frame.astype(dict.fromkeys(numbers, float))


def _ci_half_width(values: Sequence[float | None]) -> float:
    """Half-width of the 95 % confidence interval of the mean over chapters (Student's t);
    NaN with fewer than two chapters."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return math.nan
    return float(t_dist.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))


def _model_name(row: pd.Series) -> str:
    """The experiment a model driver ran (its folder name where metrics.json has none)."""
    experiment = row.get("experiment")
    return str(experiment) if isinstance(experiment, str) and experiment else str(row["driver"])


def _ordered(drives: pd.DataFrame, order: Sequence[str]) -> pd.DataFrame:
    """References first (human, sumo, then others), the trivial drivers next, then models in
    ``order``, unknown last."""
    rank = {name: k for k, name in enumerate(order)}

    def key(row: pd.Series) -> tuple[int, int, str]:
        for group, (kind, names) in enumerate(
            (("reference", REFERENCE_ORDER), ("trivial", TRIVIAL_ORDER))
        ):
            if row["kind"] == kind:
                at = names.index(row["driver"]) if row["driver"] in names else 99
                return (group, at, str(row["driver"]))
        return (2, rank.get(_model_name(row), len(rank)), str(row["driver"]))

    keys = [key(row) for _, row in drives.iterrows()]
    positions = sorted(range(len(keys)), key=keys.__getitem__)
    return drives.iloc[positions].reset_index(drop=True)


def closed_loop_table(drives: pd.DataFrame, order: Sequence[str]) -> pd.DataFrame:
    """The closed-loop table: one row per driver, reference drivers first (human, sumo), then
    the models in ``order`` (the report's experiments), models not in it last."""
    ordered = _ordered(drives, order)
    table = pd.DataFrame({"Driver": ordered["driver"].astype(str)})
    for header, metric in TABLE_COLUMNS:
        table[header] = ordered[metric].astype(float).to_numpy()
    return table


EXACT_P_MAX_MODELS = 8  # 8! = 40320 orderings: enumerated in well under a second


def _exact_p(x: pd.Series, y: pd.Series) -> float:
    """Two-sided p of Spearman's rho over all orderings of ``x`` against ``y``: spearmanr's
    p comes from a t approximation that says p = 0 for 3 models in perfect order."""
    rank_y = rankdata(y)
    centred_y = rank_y - rank_y.mean()

    def rho(rank_x: np.ndarray, axis: int = -1) -> np.ndarray:
        centred_x = rank_x - rank_x.mean(axis=axis, keepdims=True)
        cov = (centred_x * centred_y).sum(axis=axis)
        return cov / np.sqrt((centred_x**2).sum(axis=axis) * (centred_y**2).sum())

    result = permutation_test((rankdata(x),), rho, permutation_type="pairings",
                              vectorized=True, n_resamples=np.inf)  # fmt: skip
    return float(result.pvalue)


def _spearman(x: pd.Series, y: pd.Series) -> dict[str, Any]:
    """rho and p (scipy's spearmanr) of two columns over the models with both values, and
    ``p_exact`` (all orderings) for up to ``EXACT_P_MAX_MODELS``; or None and why not."""
    both = pd.concat([x, y], axis=1).dropna()
    n = len(both)
    out: dict[str, Any] = {"n": n, "rho": None, "p": None, "p_exact": None, "reason": None}
    if n < 3:
        out["reason"] = f"fewer than 3 models with both values (n={n})"
    elif both.iloc[:, 0].nunique() < 2 or both.iloc[:, 1].nunique() < 2:
        constant = [str(c) for c in both.columns if both[c].nunique() < 2]
        out["reason"] = f"constant across the models: {', '.join(constant)}"
    else:
        result = spearmanr(both.iloc[:, 0], both.iloc[:, 1])
        rho, p = float(result.statistic), float(result.pvalue)
        if math.isfinite(rho):
            out["rho"], out["p"] = rho, p
            if n <= EXACT_P_MAX_MODELS:
                out["p_exact"] = _exact_p(both.iloc[:, 0], both.iloc[:, 1])
        else:
            out["reason"] = "Spearman's rho undefined on these values"
    return out


def _per_model(open_loop: pd.DataFrame, drives: pd.DataFrame) -> pd.DataFrame:
    """One row per model experiment with a drive: its Table II open-loop columns and its
    closed-loop metrics (the mean where several drivers ran the same experiment)."""
    models = drives[drives["kind"] == "model"].copy()
    columns = ["model", *OPEN_LOOP_COLUMNS, *CLOSED_LOOP_METRICS]
    if models.empty:
        return pd.DataFrame(columns=columns)
    models["model"] = [_model_name(row) for _, row in models.iterrows()]
    closed = models.groupby("model", sort=False)[list(CLOSED_LOOP_METRICS)].mean()
    table = open_loop.drop_duplicates("Model").set_index("Model")
    for name, header in OPEN_LOOP_COLUMNS.items():
        values = table[header] if header in table else pd.Series(dtype=float)
        closed[name] = pd.to_numeric(values.reindex(closed.index), errors="coerce")
    return closed.reset_index()[columns]


def open_vs_closed(open_loop: pd.DataFrame, drives: pd.DataFrame) -> dict[str, Any]:
    """Spearman rank correlation across the model drivers of Table II's open-loop errors on
    the whole test set (``S A_δ ↓``, ``S A_v ↓``, rows by ``Model`` = experiment) with the
    closed-loop ``autonomy_pct`` and ``driving_score``. Lower errors are better and higher
    scores are, so a negative rho means open-loop accuracy goes with driving well. Per pair:
    ``n``, ``rho``, ``p`` (spearmanr), ``p_exact`` (all orderings, up to 8 models) and
    ``reason``; with fewer than 3 models or a constant column, rho and p are None and
    ``reason`` says why."""
    per_model = _per_model(open_loop, drives)
    pairs = {
        f"{open_name}~{closed}": {
            "open_loop": OPEN_LOOP_COLUMNS[open_name],
            "closed_loop": closed,
            **_spearman(per_model[open_name], per_model[closed]),
        }
        for open_name in OPEN_LOOP_COLUMNS
        for closed in CLOSED_LOOP_METRICS
    }
    return {"n_models": len(per_model), "models": list(per_model["model"]), "pairs": pairs}


def event_counts(drives: pd.DataFrame) -> pd.DataFrame:
    """Events per driver (rows) and kind (columns) from each folder's ``events.parquet``;
    a driver without the file gets no row."""
    rows = {}
    for _, row in drives.iterrows():
        path = Path(row["folder"]) / "events.parquet"
        if not path.is_file():
            log.warning("closed loop: no events.parquet for %s", row["driver"])
            continue
        kinds = pd.read_parquet(path, columns=["kind"])["kind"].astype(str).value_counts()
        rows[row["driver"]] = kinds
    counts = pd.DataFrame(rows).T.fillna(0).astype(int) if rows else pd.DataFrame()
    ordered = [*EVENT_KINDS, *sorted(set(counts.columns) - set(EVENT_KINDS))]
    return counts.reindex(columns=ordered, fill_value=0)


def most_common_failure(drives: pd.DataFrame) -> str:
    """The event kind with the most events summed over the model drivers, as a sentence."""
    models = drives[drives["kind"] == "model"]
    if models.empty:
        return "Most common failure across the models: not measured (no model drives)."
    counts = event_counts(models)
    totals = counts.sum(axis=0) if not counts.empty else pd.Series(dtype=int)
    if totals.empty or int(totals.max()) == 0:
        return f"No failure event in the drives of the {len(models)} model drivers."
    top = int(totals.max())
    kinds = [str(k) for k, v in totals.items() if int(v) == top]
    kind_text = " and ".join(f"`{k}`" for k in kinds)
    each = " each" if len(kinds) > 1 else ""
    others = ", ".join(f"{k} {int(v)}" for k, v in totals.items() if str(k) not in kinds and v)
    return (
        f"Most common failure across the {len(counts)} model drivers: {kind_text} "
        f"({top} events{each}, summed over the models"
        + (f"; then {others}" if others else "")
        + ")."
        + _intervention_reasons(models)
    )


def _intervention_reasons(models: pd.DataFrame) -> str:
    """Why the safety driver took over, summed over the models (off_road, off_route, stuck)."""
    reasons: dict[str, int] = {}
    for _, row in models.iterrows():
        path = Path(row["folder"]) / "events.parquet"
        if path.is_file():
            events = pd.read_parquet(path, columns=["kind", "detail"])
            taken_over = events[events["kind"] == "intervention"]["detail"]
            for reason, n in taken_over.value_counts().items():
                reasons[str(reason)] = reasons.get(str(reason), 0) + int(n)
    if not reasons:
        return ""
    ranked = sorted(reasons.items(), key=lambda item: -item[1])
    return " Interventions by reason: " + ", ".join(f"{r} {n}" for r, n in ranked) + "."


def _correlation_text(correlation: dict[str, Any]) -> str:
    """The paragraph answering whether open-loop accuracy predicts closed-loop driving."""
    n = correlation["n_models"]
    if n == 0:
        return "Does open-loop accuracy predict closed-loop driving? Not measured: no model drives."
    lines = [
        f"Does open-loop accuracy predict closed-loop driving? Spearman rank correlation across "
        f"the {n} driven models ({', '.join(correlation['models'])}) of Table II's errors on S "
        "(lower is better) with the closed-loop scores (higher is better); a negative rho "
        "means the more accurate model drives better.",
        "",
    ]
    for pair in correlation["pairs"].values():
        name = f"{pair['open_loop']} vs {pair['closed_loop']}"
        if pair["rho"] is None:
            lines.append(f"- {name}: not measured ({pair['reason']}).")
            continue
        rho, p = pair["rho"], pair["p"]
        p_text = f"p = {p:.3g}"
        if pair["p_exact"] is not None:  # few models: the exact p decides
            p = pair["p_exact"]
            p_text = f"exact p = {p:.3g} (t-approximation {pair['p']:.3g})"
        verdict = (
            "yes: the more accurate models drove better (p < 0.05)" if rho < 0 and p < 0.05
            else "no, the opposite: the more accurate models drove worse (p < 0.05)" if p < 0.05
            else f"not significant at this n ({'same' if rho < 0 else 'opposite'} direction)"
        )  # fmt: skip
        lines.append(f"- {name}: rho = {rho:+.3f}, {p_text}, n = {pair['n']}: {verdict}.")
    return "\n".join(lines)


def _markdown_table(table: pd.DataFrame) -> str:
    shown = table.astype(object)
    for column in table.columns[1:]:
        integer = column in COUNT_COLUMNS
        shown[column] = [
            "" if pd.isna(v) else f"{v:.0f}" if integer else f"{v:.1f}" if "%" in column
            else f"{v:.3g}"
            for v in table[column]
        ]  # fmt: skip
    return shown.to_markdown(index=False, disable_numparse=True)


def _chapter_steps(folder: Path, columns: list[str] | None = None) -> pd.DataFrame:
    return pd.read_parquet(folder / "steps.parquet", columns=columns)


def longest_common_chapter(drives: pd.DataFrame) -> tuple[str, int] | None:
    """The longest test chapter (route length, else steps) that every driver drove."""
    common: pd.Series | None = None
    for _, row in drives.iterrows():
        folder = Path(row["folder"])
        if not (folder / "steps.parquet").is_file():
            return None
        steps = _chapter_steps(folder, ["route", "chapter", "route_length_m"])
        length = steps.groupby(["route", "chapter"]).agg(
            length_m=("route_length_m", "max"), steps=("route", "size")
        )
        size = length["length_m"].fillna(0) * 1e6 + length["steps"]  # length first, then steps
        common = size if common is None else common[common.index.isin(size.index)]
    if common is None or common.empty:
        return None
    route, chapter = common.idxmax()
    return str(route), int(chapter)


def _chapter_figure(drives: pd.DataFrame, path: Path) -> Path | None:
    chapter = longest_common_chapter(drives)
    if chapter is None:
        log.warning("closed loop: no test chapter that every driver drove: no chapter figure")
        return None
    route, number = chapter
    panels = {}
    for _, row in drives.iterrows():
        folder = Path(row["folder"])
        steps = _chapter_steps(folder)
        steps = steps[(steps["route"] == route) & (steps["chapter"] == number)]
        events_path = folder / "events.parquet"
        events = pd.read_parquet(events_path) if events_path.is_file() else pd.DataFrame()
        if len(events):
            events = events[(events["route"] == route) & (events["chapter"] == number)]
        panels[str(row["driver"])] = (steps.reset_index(drop=True), events)
    title = f"Closed-loop drives of test chapter {route}:{number} (grey: the recorded human)"
    return plot_chapters_grid(panels, path, title)


def _drive_video(drives: pd.DataFrame) -> Path | None:
    """One drive video for the report, the first model's in the table order that has one. It
    stays in its drive's DVC-tracked folder (a video is too large for git); the report links
    to it."""
    candidates = [*drives[drives["kind"] == "model"]["folder"], *drives["folder"]]
    for folder in candidates:
        for name in VIDEO_NAMES:
            if (Path(folder) / name).is_file():
                return Path(folder) / name
    return None


FLOOR_DRIVERS = ("stand_still", "constant")


def floors_text(drives: pd.DataFrame) -> str:
    """Whether every model beats the floors (stand-still, the constant training mean) on both
    autonomy and driving score: the check that the scores rank drivers at all."""
    floors = drives[drives["driver"].isin(FLOOR_DRIVERS)]
    models = drives[drives["kind"] == "model"]
    if floors.empty or models.empty:
        return "Floors: not measured (no stand-still or constant drive, or no model drive)."
    best = {m: float(floors[m].max()) for m in CLOSED_LOOP_METRICS}
    below = [
        f"{_model_name(row)} ({', '.join(m for m in CLOSED_LOOP_METRICS if not row[m] > best[m])})"
        for _, row in models.iterrows()
        if not all(row[m] > best[m] for m in CLOSED_LOOP_METRICS)
    ]
    floor_text = ", ".join(
        f"{r.driver}: autonomy {r.autonomy_pct:.1f} %, driving score {r.driving_score:.2g}"
        for r in floors.itertuples()
    )
    if not below:
        return f"Floors ({floor_text}): every one of the {len(models)} models scores above them."
    return (
        f"Floors ({floor_text}): {len(below)} of the {len(models)} models do not score above "
        f"them: {'; '.join(below)}."
    )


def _chapters_text(drives: pd.DataFrame) -> str:
    """What was driven: the chapter cut (``drive.max_chapter_s``) and the chapters whose
    simulator process died (retried once; failed twice: left out of that driver's scores)."""
    cuts = sorted({float(c) for c in drives["max_chapter_s"] if c == c})
    if cuts:
        cut = ", ".join(f"{c:g}" for c in cuts)
        text = f"Each test chapter was driven over its first {cut} s only (`drive.max_chapter_s`)."
    else:
        text = "Each test chapter was driven whole."
    lost = drives[drives["chapters_failed"].fillna(0) > 0]
    retried = int(drives["chapters_retried"].fillna(0).sum())
    text += f" Chapters retried after their simulator process died: {retried}"
    if lost.empty:
        return text + "; failed: none."
    names = ", ".join(f"{r.driver} ({int(r.chapters_failed)})" for r in lost.itertuples())
    return text + f"; failed twice and left out of the scores: {names}."


def write_closed_loop(
    drive_dir: Path, reports_dir: Path, order: Sequence[str], open_loop: pd.DataFrame
) -> list[Path]:
    """Write the closed-loop files to ``reports_dir`` and return them; nothing (and []) when
    ``drive_dir`` does not exist, so worlds without drives keep the report they had."""
    drive_dir, reports_dir = Path(drive_dir), Path(reports_dir)
    if not drive_dir.is_dir():
        log.info("closed loop: no %s: no closed-loop part in the report", drive_dir)
        return []
    drives = _ordered(read_drives(drive_dir), order)
    table = closed_loop_table(drives, order)
    written = [reports_dir / "closed_loop.csv", reports_dir / "closed_loop.md"]
    write_csv(table, written[0])
    figure = video = None
    if len(drives):
        figure = _chapter_figure(drives, reports_dir / "closed_loop_chapter.png")
        video = _drive_video(drives)
    text = [
        "# Closed-loop driving\n",
        "Each driver drove the test chapters in the simulator: the models, the recorded human "
        "replayed, SUMO's own driver on the same route, and three floors that see nothing "
        "(stand-still, the constant training-mean command, the human's CAN replayed by "
        "place), through the same steering and speed commands as the models. Completion (CARLA "
        "leaderboard): % of the route driven before the first intervention, its mean over the "
        "chapters with the 95 % confidence half-width over them (CI ±); progress with resets: "
        "% of the route reached at all. Autonomy (PilotNet): % of the time, each intervention "
        "charged 6 s and idle time (standing with no light or road user to wait for) charged "
        "whole; the 1 m lane rule charges instead every time the car got more than 1 m off "
        "the lane centre. Driving score: completion times a penalty factor per intervention "
        "and CARLA's per infraction (`drive.score.penalties` of conf/drive.yaml). "
        "Collisions are footprint contacts; SUMO's lane-based contact reports "
        "are listed as a diagnostic only. Off-road in seconds; speeding: share of the moving "
        "time above the limit; jerk and lateral acceleration: 95th percentiles, reset steps "
        "left out; speed / human: mean speed over the human's at the same places.\n",
    ]
    if drives.empty:
        text.append(f"Not measured: no drive with a metrics.json in {drive_dir}.\n")
    else:
        text.append(_markdown_table(table) + "\n")
        text.append(_chapters_text(drives) + "\n")
        text.append(floors_text(drives) + "\n")
    correlation = open_vs_closed(open_loop, drives)
    text += [_correlation_text(correlation) + "\n", most_common_failure(drives) + "\n"]
    if figure is not None:
        text.append(f"![all drivers on one test chapter]({figure.name})\n")
        written.append(figure)
    if video is not None:
        link = Path(os.path.relpath(video.resolve(), reports_dir.resolve())).as_posix()
        text.append(f"Video of one drive (in its drive's DVC-tracked folder): [{link}]({link}).\n")
    with atomic_path(written[1]) as tmp:
        tmp.write_text("\n".join(text))
    log.info("closed loop: %s", [str(p) for p in written])
    return written
