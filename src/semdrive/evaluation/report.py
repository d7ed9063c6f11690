"""The ``report`` stage: the paper's Table II and figures, rebuilt from the stages' files.

The table takes, per experiment, the evaluate stage's metrics of each seed
(``<evaluation_dir>/<experiment>/seed<k>/metrics.json``, beside the evaluated run's
``training.json``; DVC-tracked, so a restored or partial ``dvc repro`` rebuilds it; MLflow is
the comparison UI, not the source) and lays them out as Table II: the model's parts, then
A_delta, A_v and H on S and A_delta, A_v on A, B, C, and each model's training budget. It
is written as Markdown and CSV with the sample count of every subset. The figures read the
evaluate stage's prediction tables: the tolerance bands near crosswalks, lights and yield
signs (Figure 5), predicted against human speed and steering over one test chapter, and the
attention weights while approaching a traffic light.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt  # headless: matplotlib picks the Agg backend itself
import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf
from scipy.stats import t as t_dist
from scipy.stats import ttest_ind_from_stats

from semdrive.config import size_tag
from semdrive.evaluation.closed_loop_report import write_closed_loop
from semdrive.evaluation.drivelets import DriveletClusters, drivelet_columns
from semdrive.evaluation.metrics import SITUATIONS, evaluation_metrics, flat_metrics
from semdrive.io import atomic_path, write_csv

log = logging.getLogger(__name__)
SUBSET_TITLES = {
    "S": "S: whole test set",
    "A": "A: light or crosswalk",
    "B": "B: curved rural road",
    "C": "C: intersection",
}
#: The columns of Table II after the model's parts: (subset, metric, header).
METRIC_COLUMNS = [
    ("S", "A_delta_deg2", "S A_δ ↓"), ("S", "A_v_kmh2", "S A_v ↓"), ("S", "H_percent", "S H ↑"),
    ("S", "H_forecast_percent", "S H forecast ↑"),
    ("A", "A_delta_deg2", "A A_δ ↓"), ("A", "A_v_kmh2", "A A_v ↓"),
    ("B", "A_delta_deg2", "B A_δ ↓"), ("B", "A_v_kmh2", "B A_v ↓"),
    ("C", "A_delta_deg2", "C A_δ ↓"), ("C", "A_v_kmh2", "C A_v ↓"),
]  # fmt: skip
PART_COLUMNS = ("Camera", "Render", "SemMap", "SegMask", "Attention", "Hu-like")


def model_parts(parts: dict[str, Any] | None) -> dict[str, str]:
    """Table II's part columns from a run's ``model_parts`` (what the trained module
    declared: ``ImitationModule.describe``); empty cells without them."""
    parts = parts or {}
    check = {
        "Camera": "camera", "SemMap": "semantic_map", "SegMask": "segmentation_masks",
        "Attention": "attention", "Hu-like": "human_like",
    }  # fmt: skip
    columns = {column: "✓" if parts.get(key) else "" for column, key in check.items()}
    columns["Render"] = {"here": "H", "tomtom": "T"}.get(str(parts.get("render")), "")
    return {column: columns[column] for column in PART_COLUMNS}


@dataclass(frozen=True)
class EvaluatedRun:
    """One evaluated model (one seed): its test metrics (MLflow-style flat keys), what its
    training was given and got (``training.json``), and its wall times where recorded."""

    name: str
    seed: str
    metrics: dict[str, float]
    training: dict[str, Any]
    folder: Path


def evaluated_runs(
    evaluation_dir: Path, experiments: Sequence[str], folder_suffix: str = ""
) -> dict[str, list[EvaluatedRun]]:
    """Per experiment, its evaluated seeds (``<name><suffix>/seed<k>/metrics.json``), or the
    one run of a folder holding ``metrics.json`` itself (the baselines); empty where none."""
    out: dict[str, list[EvaluatedRun]] = {}
    for name in experiments:
        folder = evaluation_dir / f"{name}{folder_suffix}"
        if not (folder / "metrics.json").is_file() and not folder.is_dir():
            folder = evaluation_dir / name  # the baselines have no size suffix
        runs = [folder] if (folder / "metrics.json").is_file() else sorted(
            (p for p in folder.glob("seed*") if (p / "metrics.json").is_file()),
            key=lambda p: int(p.name[4:]) if p.name[4:].isdigit() else 0,
        )  # fmt: skip
        out[name] = [_read_run(name, run) for run in runs]
    return out


def _read_run(name: str, folder: Path) -> EvaluatedRun:
    metrics = flat_metrics(json.loads((folder / "metrics.json").read_text()))
    training_file = folder / "training.json"
    training = json.loads(training_file.read_text()) if training_file.is_file() else {}
    seed = str(training.get("seed", folder.name.removeprefix("seed")))
    return EvaluatedRun(name, seed, metrics, training, folder)


def _mean_std(runs: Sequence[EvaluatedRun], key: str) -> tuple[float | None, float | None]:
    values = [r.metrics[key] for r in runs if key in r.metrics]
    if not values:
        return None, None
    std = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return float(np.mean(values)), std


def results_table(runs: dict[str, Sequence[EvaluatedRun]]) -> pd.DataFrame:
    """One row per experiment: the mean over its seeds' runs, and ``<column> ±`` the
    standard deviation across them (empty with one seed)."""
    rows = []
    for name, seed_runs in runs.items():
        if not seed_runs:
            log.warning("no evaluated run of %s: left out of the table", name)
            continue
        training = seed_runs[0].training
        cfg_id = str(training.get("paper_model_id", ""))
        parts = model_parts(training.get("model_parts"))
        row: dict[str, Any] = {"Model": name, "Paper id": cfg_id, **parts, "Seeds": len(seed_runs)}
        columns = [(f"test/{subset}/{metric}", header) for subset, metric, header in METRIC_COLUMNS]
        columns += [
            (f"test/{situation}/speed_within_1mps_percent", f"{situation} within 1 m/s %")
            for situation in SITUATIONS
        ]
        for key, header in columns:
            row[header], row[f"{header} ±"] = _mean_std(seed_runs, key)
        rows.append(row)
    return pd.DataFrame(rows)


def budget_rows(
    runs: dict[str, Sequence[EvaluatedRun]], runs_dir: Path | None
) -> list[dict[str, Any]]:
    """Each trained model's budget: epochs run of the cap, the best epoch, training sequences
    and the training's wall time (from the uncached run files, where there are some)."""
    rows = []
    for name, seed_runs in runs.items():
        trained = [r for r in seed_runs if "epochs" in r.training]
        if not trained:
            continue
        walls = []
        for run in trained:
            run_file = None if runs_dir is None else runs_dir / name / f"seed{run.seed}.json"
            if run_file is not None and run_file.is_file():
                walls.append(json.loads(run_file.read_text()).get("train_wall_s"))
        walls = [w for w in walls if w is not None]
        rows.append({
            "model": name,
            "seeds": len(trained),
            "epochs": "/".join(str(r.training["epochs"]) for r in trained),
            "cap": "/".join(str(r.training["max_epochs"]) for r in trained),
            "best epoch": "/".join(str(r.training["best_epoch"]) for r in trained),
            "sequences per seed": int(np.mean([r.training["sequences"] for r in trained])),
            "training wall s per seed": round(float(np.mean(walls))) if walls else None,
        })  # fmt: skip
    return rows


def _budget_markdown(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    table = pd.DataFrame(rows).astype(object).where(lambda f: f.notna(), "")
    return (
        "\n\n## Training budgets\n\nEvery network trains under the same rule (conf/size/: "
        "the same epoch cap and batches per epoch, the learning-rate schedule spread over "
        "that cap); the evaluated checkpoint is the epoch with the lowest validation loss. "
        "Epochs and best epoch per seed (0-based); wall time on this run's machine.\n\n"
        + table.to_markdown(index=False, disable_numparse=True)
        + "\n"
    )


#: Where a GAN's held-out discriminator accuracy shows a game: better than chance, not won.
PLAYING_ACCURACY = (0.55, 0.85)


def discriminator_rows(runs: dict[str, Sequence[EvaluatedRun]]) -> list[dict[str, Any]]:
    """Each GAN run's held-out discriminator accuracy per epoch (``val_d_accuracy`` of its
    training history) and whether every epoch stayed within :data:`PLAYING_ACCURACY`."""
    low, high = PLAYING_ACCURACY
    rows = []
    for name, seed_runs in runs.items():
        for run in seed_runs:
            curve = [h["val_d_accuracy"] for h in run.training.get("history", [])
                     if "val_d_accuracy" in h]  # fmt: skip
            if curve:
                rows.append({
                    "model": name, "seed": run.seed,
                    "val accuracy per epoch": " ".join(f"{a:.2f}" for a in curve),
                    f"within {low}-{high}": "yes" if all(low <= a <= high for a in curve)
                    else "no",
                })  # fmt: skip
    return rows


def _discriminator_markdown(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    return (
        "\n\n## The GAN's discriminator\n\nHeld-out (validation) accuracy of the human-vs-model "
        "drivelet discriminator after each epoch: 0.5 is a discriminator that cannot tell, 1.0 "
        "one that has won; between 0.55 and 0.85 the two networks play.\n\n"
        + pd.DataFrame(rows).to_markdown(index=False, disable_numparse=True)
        + "\n"
    )


@dataclass(frozen=True)
class Claim:
    """A claim of the paper as a comparison of two Table II cells: the best of ``better``
    against ``than`` in ``column``. It holds when the improvement is larger than the seeds'
    spread (the std of the difference, sqrt(std_a² + std_b²))."""

    text: str
    better: tuple[str, ...]
    than: str
    column: str
    higher_is_better: bool


MAP_MODELS = ("full", "attention", "semantic")
CLAIMS = (
    Claim("maps improve steering over the camera only", MAP_MODELS, "camera", "S A_δ ↓", False),
    Claim("maps improve speed over the camera only", MAP_MODELS, "camera", "S A_v ↓", False),
    Claim("the camera-free model fails on speed", ("camera",), "maps_only", "S A_v ↓", False),
    Claim(  # against segmask: the same masks and budget, without the attention
        "attention improves speed near traffic lights",
        ("attention",),
        "segmask",
        "near_traffic_light within 1 m/s %",
        True,
    ),
    Claim("the GAN raises human-likeness", ("humanlike",), "semantic", "S H ↑", True),
    Claim("the GAN raises human-likeness (with attention)", ("full",), "attention", "S H ↑", True),
)


def welch(
    mean_a: float, std_a: float, n_a: int, mean_b: float, std_b: float, n_b: int
) -> tuple[float, float, float]:
    """Welch's t-test of mean_a - mean_b over seeds: (two-sided p, 95 % confidence interval of
    the difference, low and high), Welch-Satterthwaite degrees of freedom."""
    p = float(ttest_ind_from_stats(mean_a, std_a, n_a, mean_b, std_b, n_b, equal_var=False).pvalue)
    va, vb = std_a**2 / n_a, std_b**2 / n_b
    se = math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (n_a - 1) + vb**2 / (n_b - 1)) if se > 0 else 1.0
    half = float(t_dist.ppf(0.975, dof)) * se
    diff = mean_a - mean_b
    return p, diff - half, diff + half


def claim_verdicts(table: pd.DataFrame) -> list[dict[str, Any]]:
    """Each claim of ``CLAIMS`` judged by Welch's t-test over the two models' seeds:
    ``holds`` (p < 0.05 in the claimed direction), ``opposite`` (p < 0.05 the other way),
    ``undecided``, or ``one seed: no test``. ``improvement`` and its confidence interval
    (``ci_low``, ``ci_high``) are signed so that positive is the claimed direction."""
    rows = table.set_index("Model")
    verdicts = []
    for claim in CLAIMS:
        column, sign = claim.column, 1.0 if claim.higher_is_better else -1.0

        def measured(model: str, column: str = column) -> bool:
            return model in rows.index and pd.notna(rows.at[model, column])

        # a subset without samples (a small world) leaves a metric unmeasured: no verdict
        present = [m for m in claim.better if measured(m)]
        if not present or not measured(claim.than):
            continue
        # the best of the candidate models is the one the claim is about
        a = max(present, key=lambda m: sign * float(rows.at[m, column]))
        b = claim.than
        means = [float(rows.at[m, column]) for m in (a, b)]
        diff = sign * (means[0] - means[1])
        stds = [rows.at[m, f"{column} ±"] for m in (a, b)]
        seeds = [int(rows.at[m, "Seeds"]) for m in (a, b)]
        p = low = high = float("nan")
        if any(v is None or pd.isna(v) for v in stds) or min(seeds) < 2:
            verdict = "one seed: no test"
        else:
            p, low, high = welch(means[0], float(stds[0]), seeds[0],
                                 means[1], float(stds[1]), seeds[1])  # fmt: skip
            low, high = sorted((sign * low, sign * high))
            verdict = (
                "undecided" if not p < 0.05 else "holds" if diff > 0 else "opposite"
            )  # fmt: skip
        verdicts.append(
            {"claim": claim.text, "models": f"{a} vs {b}", "column": column, "improvement": diff,
             "ci_low": low, "ci_high": high, "p": p, "seeds": f"{seeds[0]} vs {seeds[1]}",
             "verdict": verdict}
        )  # fmt: skip
    return verdicts


def _claims_markdown(verdicts: list[dict[str, Any]]) -> str:
    if not verdicts:
        return ""
    lines = [
        "\n\n## The paper's claims\n",
        "Improvement of the first model over the second (positive = in the claimed direction), "
        "with the 95 % confidence interval and the two-sided p of Welch's t-test over the "
        "seeds: holds or opposite at p < 0.05, else undecided.\n",
        "| claim | models | seeds | column | improvement | 95 % CI | p | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v in verdicts:
        ci = "" if pd.isna(v["ci_low"]) else f"[{v['ci_low']:.4g}, {v['ci_high']:.4g}]"
        p = "" if pd.isna(v["p"]) else f"{v['p']:.3g}"
        lines.append(
            f"| {v['claim']} | {v['models']} | {v['seeds']} | {v['column']} | "
            f"{v['improvement']:.4g} | {ci} | {p} | {v['verdict']} |"
        )
    return "\n".join(lines) + "\n"


def constant_baseline_row(predictions: pd.DataFrame, clusters_file: Path) -> dict[str, Any]:
    """Table II's columns for a model that always predicts the training split's mean
    steering and speed: the floor a trained model has to beat, on the same samples."""
    clusters = DriveletClusters.load(clusters_file)
    constant = predictions.copy()
    for column in drivelet_columns("pred"):
        constant[column] = clusters.mean[0 if "steering" in column else 1]
    metrics = evaluation_metrics(constant, clusters)
    row: dict[str, Any] = {"Model": "constant (training mean)", "Paper id": "-"}
    row.update(dict.fromkeys(PART_COLUMNS, ""))
    row["Seeds"] = ""
    for subset, metric, header in METRIC_COLUMNS:
        row[header] = metrics.get(subset, {}).get(metric)
    for situation in SITUATIONS:
        row[f"{situation} within 1 m/s %"] = metrics[situation]["speed_within_1mps_percent"]
    return row


def _cell(column: str, value: object) -> object:
    """Percentages with one decimal, errors with four significant digits, gaps empty."""
    if value is None:
        return ""
    if not isinstance(value, float):
        return value
    if pd.isna(value):
        return ""
    return f"{value:.1f}" if "H" in column or "%" in column else f"{value:.4g}"


def _markdown(table: pd.DataFrame, counts: dict[str, int], title: str) -> str:
    spreads = [c for c in table.columns if c.endswith(" ±")]
    shown = table.drop(columns=spreads).astype(object)
    for column in shown.columns:
        cells = [_cell(column, v) for v in shown[column]]
        if f"{column} ±" in table:  # mean ± std across seeds
            stds = [_cell(column, v) for v in table[f"{column} ±"]]
            cells = [
                f"{c} ± {d}" if c != "" and d != "" else c for c, d in zip(cells, stds, strict=True)
            ]
        shown[column] = cells
    count_text = ", ".join(f"{SUBSET_TITLES.get(k, k)} {v}" for k, v in counts.items())
    return (
        f"# {title}\n\nA_δ: MSE of the steering-wheel angle at t+1 s (deg²); A_v: MSE of the "
        "speed at t+1 s ((km/h)²); H: human-likeness (%), the paper's reading: the human's "
        "2 s window (t+1..t+3 s) and the model's t+1 s predictions made at t, t+1, t+2 s "
        "in the same one of the world's k-means clusters (`pipeline.n_clusters`); H "
        "forecast: the model's t+1..t+3 s forecast made at t alone in the human window's "
        "cluster; the last columns: share of speed "
        "predictions within 1 m/s of the human within 80 m of a crosswalk, traffic light, "
        f"yield sign. Test samples: {count_text}.\n\n"
        + shown.to_markdown(index=False, disable_numparse=True)
        + "\n"
    )


def _predictions(evaluation_dir: Path, names: Sequence[str]) -> dict[str, pd.DataFrame]:
    """Each model's prediction table for the figures: ``<name>/predictions.parquet``, or
    under the pipeline's per-seed folders the lowest seed's (``<name>/seed<k>/``)."""
    tables = {}
    for name in names:
        folder = evaluation_dir / name
        seeds = sorted(folder.glob("seed*/predictions.parquet"), key=lambda p: p.parent.name)
        candidates = [folder / "predictions.parquet", *seeds]
        path = next((c for c in candidates if c.is_file()), None)
        if path is not None:
            tables[name] = pd.read_parquet(path)
    return tables


def _save(figure: plt.Figure, path: Path) -> None:
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(figure)


def tolerance_figure(table: pd.DataFrame, path: Path, caption: str) -> None:
    columns = [f"{s} within 1 m/s %" for s in SITUATIONS]
    data = table.set_index("Model")[columns].astype(float)  # None: no sample near one
    data.columns = [s.replace("near_", "").replace("_", " ") for s in SITUATIONS]
    figure, axes = plt.subplots(figsize=(9, 4))
    data.T.plot.bar(ax=axes, width=0.85, rot=0, colormap="tab20")  # 10 models + baseline
    axes.set_ylabel("speed predictions within 1 m/s (%)")
    axes.set_xlabel("within 80 m of a ...")
    axes.set_title(caption, fontsize=9)
    axes.legend(ncol=5, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    _save(figure, path)


def _chapter(tables: dict[str, pd.DataFrame], chapter: str | None) -> tuple[str, int]:
    any_table = next(iter(tables.values()))
    if chapter and chapter != "longest":
        route, number = chapter.rsplit(":", 1)
        return route, int(number)
    sizes = any_table.groupby(["route", "chapter"]).size()
    route, number = sizes.idxmax()
    return str(route), int(number)


def chapter_figure(
    tables: dict[str, pd.DataFrame], models: Sequence[str], chapter: str | None, path: Path
) -> str:
    """Predicted and human speed and steering over one test chapter; returns its name."""
    route, number = _chapter(tables, chapter)
    figure, (speed, steering) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    human_drawn = False
    for name in models:
        if name not in tables:
            continue
        rows = tables[name]
        rows = rows[(rows.route == route) & (rows.chapter == number)]
        time = rows["time"] - rows["time"].min()
        if not human_drawn:
            speed.plot(time, rows["human_speed_kmh_1s"], "k-", lw=2, label="human")
            steering.plot(time, rows["human_steering_deg_1s"], "k-", lw=2, label="human")
            human_drawn = True
        speed.plot(time, rows["pred_speed_kmh_1s"], lw=1, label=name)
        steering.plot(time, rows["pred_steering_deg_1s"], lw=1, label=name)
    speed.set_ylabel("speed at t+1 s (km/h)")
    steering.set_ylabel("steering-wheel angle at t+1 s (deg)")
    steering.set_xlabel("time in chapter (s)")
    speed.set_title(f"test chapter {route}:{number}, one prediction per second", fontsize=9)
    speed.legend(fontsize=7, ncol=4)
    _save(figure, path)
    return f"{route}:{number}"


def placeholder_figure(path: Path, text: str) -> None:
    """A figure saying why there is nothing to draw: the stage's outputs stay the same files
    whatever the data and the experiments run."""
    figure, axes = plt.subplots(figsize=(8, 4))
    axes.text(0.5, 0.5, text, ha="center")
    axes.set_axis_off()
    _save(figure, path)


def attention_figure(table: pd.DataFrame, name: str, path: Path, top: int = 6) -> str | None:
    """Attention weights of the most promoted classes against the distance to the next
    traffic light, over the test samples approaching one (within 80 m)."""
    weights = [c for c in table.columns if c.startswith("attention_")]
    if not weights:
        return None
    near = table[table["distance_to_traffic_light_m"] < 80]
    if near.empty:
        placeholder_figure(path, "no test sample within 80 m of a traffic light")
        return name
    bins = pd.cut(near["distance_to_traffic_light_m"], bins=range(0, 81, 5))
    mean = near.groupby(bins, observed=True)[weights].mean()
    far = table[~(table["distance_to_traffic_light_m"] < 80)][weights].mean()
    chosen = near[weights].mean().sort_values(ascending=False).index[:top]
    figure, axes = plt.subplots(figsize=(8, 4))
    centres = [interval.mid for interval in mean.index]
    for column in chosen:
        line = axes.plot(centres, mean[column], marker="o", ms=3, label=column[10:])
        axes.axhline(far[column], color=line[0].get_color(), ls=":", lw=0.8)
    axes.invert_xaxis()
    axes.set_xlabel("distance to the next traffic light (m)")
    axes.set_ylabel("attention weight at step t")
    axes.set_title(
        f"{name}: mean attention while approaching a traffic light ({len(near)} test samples;"
        " dotted: away from lights)",
        fontsize=9,
    )
    axes.legend(fontsize=7, ncol=3)
    _save(figure, path)
    return name


def _seed_predictions(evaluation_dir: Path, name: str) -> list[pd.DataFrame]:
    """Every seed's test predictions of ``name`` (or its one unseeded table)."""
    folder = evaluation_dir / name
    paths = sorted(folder.glob("seed*/predictions.parquet")) or sorted(
        folder.glob("predictions.parquet")
    )
    return [pd.read_parquet(path) for path in paths]


def _near_and_away(
    tables: Sequence[pd.DataFrame],
    value: Callable[[pd.DataFrame], pd.Series],
    distance: str,
    near_m: float,
    away_m: float,
) -> dict[str, Any]:
    """Per seed, the mean of ``value`` within ``near_m`` of a feature (``distance`` column) and
    away from it (none within ``away_m``); their means over the seeds and the number of seeds
    in which it is larger near."""
    near, away = [], []
    for table in tables:
        values, metres = value(table), table[distance]
        near.append(float(values[metres < near_m].mean()))
        away.append(float(values[~(metres < away_m)].mean()))
    near_arr, away_arr = np.array(near), np.array(away)
    first = tables[0][distance]
    return {
        "seeds": len(tables), "near": float(near_arr.mean()), "away": float(away_arr.mean()),
        "larger_near_in_seeds": int((near_arr > away_arr).sum()),
        "near_samples": int((first < near_m).sum()), "away_samples": int((~(first < away_m)).sum()),
    }  # fmt: skip


def traffic_light_attention(
    evaluation_dir: Path, name: str, near_m: float = 30.0, away_m: float = 80.0
) -> dict[str, Any] | None:
    """The attention weight of the traffic-light class within ``near_m`` of a light and away
    from lights (none within ``away_m``), per seed's test predictions of ``name``: by
    magnitude (the probe: the sign of a weight is arbitrary, the mask is scaled by it either
    way) and signed."""
    tables = _seed_predictions(evaluation_dir, name)
    if not tables or any("attention_traffic_light" not in t for t in tables):
        return None
    column, distance = "attention_traffic_light", "distance_to_traffic_light_m"
    magnitude = _near_and_away(tables, lambda t: t[column].abs(), distance, near_m, away_m)
    signed = _near_and_away(tables, lambda t: t[column], distance, near_m, away_m)
    return {"model": name, "near_m": near_m, "away_m": away_m, **magnitude,
            "near_signed": signed["near"], "away_signed": signed["away"]}  # fmt: skip


#: The counterfactual probes: (class whose mask is zeroed, the distance column it is judged by).
COUNTERFACTUALS = (("traffic_light", "distance_to_traffic_light_m"),
                   ("person", "distance_to_crosswalk_m"))  # fmt: skip


def counterfactual_speed(
    evaluation_dir: Path, name: str, near_m: float = 50.0, away_m: float = 80.0
) -> list[dict[str, Any]]:
    """How much ``name``'s t+1 s speed changes (|km/h|) when a class's mask is zeroed, within
    ``near_m`` of the class's map feature (lights; crosswalks for people) and away from it:
    a model that uses the class changes its speed near the feature and hardly away from it."""
    tables = _seed_predictions(evaluation_dir, name)
    rows = []
    for probe, distance in COUNTERFACTUALS:
        column = f"pred_speed_kmh_1s_without_{probe}"
        if not tables or any(column not in t for t in tables):
            continue
        change = _near_and_away(
            tables, lambda t, c=column: (t[c] - t["pred_speed_kmh_1s"]).abs(), distance,
            near_m, away_m,
        )  # fmt: skip
        rows.append({"model": name, "probe": probe, "near_m": near_m, "away_m": away_m, **change})
    return rows


def _traffic_light_markdown(
    rows: Sequence[dict[str, Any]], counterfactuals: Sequence[dict[str, Any]] = ()
) -> str:
    if not rows and not counterfactuals:
        return ""
    lines = ["", "## Attention near traffic lights", ""]
    if rows:
        near_m, away_m = rows[0]["near_m"], rows[0]["away_m"]
        lines += [
            "Weight of the traffic-light class at step t, test split (means over the seeds): "
            "its magnitude (the probe: the mask is scaled by the weight whatever its sign) and "
            "its signed value.", "",
            f"| model | magnitude within {near_m:g} m of a light | magnitude away (none "
            f"within {away_m:g} m) | seeds larger near | signed near | signed away |",
            "|---|---|---|---|---|---|",
        ]  # fmt: skip
        for r in rows:
            lines.append(
                f"| {r['model']} | {r['near']:.3f} ({r['near_samples']} samples) | "
                f"{r['away']:.3f} ({r['away_samples']}) | "
                f"{r['larger_near_in_seeds']}/{r['seeds']} | {r['near_signed']:.3f} | "
                f"{r['away_signed']:.3f} |"
            )
    if counterfactuals:
        near_m, away_m = counterfactuals[0]["near_m"], counterfactuals[0]["away_m"]
        lines += [
            "", "Counterfactual: the change of the predicted t+1 s speed (|km/h|, mean over the "
            "samples, then the seeds) when one class's confidence mask is zeroed at every "
            f"history step, within {near_m:g} m of the class's map feature (traffic lights; "
            f"crosswalks for people) and away from it (none within {away_m:g} m). segmask reads "
            "the same masks without the attention.", "",
            "| model | zeroed mask | near | away | seeds larger near |", "|---|---|---|---|---|",
        ]  # fmt: skip
        for r in counterfactuals:
            lines.append(
                f"| {r['model']} | {r['probe'].replace('_', ' ')} | {r['near']:.3f} "
                f"({r['near_samples']} samples) | {r['away']:.3f} ({r['away_samples']}) | "
                f"{r['larger_near_in_seeds']}/{r['seeds']} |"
            )
    return "\n".join(lines) + "\n"


def learning_curves(
    runs: dict[str, Sequence[EvaluatedRun]],
) -> dict[str, list[dict[str, tuple[np.ndarray, np.ndarray]]]]:
    """Per model and seed: train and validation loss (epoch means) against the training
    sequences seen, from the runs' ``training.json``."""
    curves: dict[str, list[dict[str, tuple[np.ndarray, np.ndarray]]]] = {}
    for name, seed_runs in runs.items():
        for run in seed_runs:
            history = run.training.get("history") or []
            if not history:
                continue
            by_split = {}
            for split in ("train", "val"):
                rows = [h for h in history if f"{split}_loss" in h]
                by_split[split] = (
                    np.asarray([h["sequences"] for h in rows], dtype=float),
                    np.asarray([h[f"{split}_loss"] for h in rows], dtype=float),
                )
            curves.setdefault(name, []).append(by_split)
    return curves


def learning_curves_figure(
    curves: dict[str, list[dict[str, tuple[np.ndarray, np.ndarray]]]], path: Path, caption: str
) -> None:
    """One line per model and seed (a model's seeds share its colour)."""
    figure, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    colours = plt.get_cmap("tab20").colors
    for k, (name, seeds) in enumerate(curves.items()):
        for i, by_split in enumerate(seeds):
            for ax, split in zip(axes, ("train", "val"), strict=True):
                x, y = by_split[split]
                label = name if i == 0 else None
                if len(x):
                    ax.plot(x, y, marker="o", markersize=3, color=colours[k % 20], label=label)
    for ax, split in zip(axes, ("training loss (epoch mean)", "validation loss"), strict=True):
        ax.set_title(split)
        ax.set_xlabel("training sequences seen")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("SmoothL1 imitation loss")
    axes[1].legend(fontsize=8, ncol=2)
    figure.suptitle(caption, fontsize=10)
    _save(figure, path)


def ablation_markdown(path: Path) -> str:
    if not path.is_file():
        return ""
    ablation = json.loads(path.read_text())
    lines = ["", "## Feature-group ablation", "",
             f"Model `{ablation['experiment']}` (semantic map vector only), retrained without "
             "each group of Table I; growth of the test MSE on S without the group:", "",
             "| signal | ranking | " + " | ".join(f"group {g}" for g in range(1, 7)) + " |",
             "|---|---|" + "---|" * 6]  # fmt: skip
    for signal, rows in ablation["ranking"].items():
        by_group = {r["group"]: r["increase"] for r in rows}
        cells = [f"{by_group.get(g, float('nan')):+.4g}" for g in range(1, 7)]
        ranking = ablation["ranking_text"][signal]
        lines.append(f"| {signal} | {ranking} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def build_report(cfg: DictConfig) -> dict[str, Any]:
    """Write the table and the figures to ``cfg.out_dir``; return what was written."""
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    experiments = list(cfg.experiments)
    suffix = size_tag(str(cfg.training_size), str(cfg.world.name))
    runs = evaluated_runs(Path(cfg.evaluation_dir), experiments, suffix)
    table = results_table(runs)
    if table.empty:
        raise ValueError("no evaluated runs to report: run the evaluate stage first")
    tables = _predictions(Path(cfg.evaluation_dir), list(table["Model"]))
    counts = {}
    if tables:
        any_table = next(iter(tables.values()))
        counts = {c[3:]: int(any_table[c].sum()) for c in any_table if c.startswith("in_")}
    clusters_file = Path(cfg.clusters)
    if tables and clusters_file.is_file():
        baseline = constant_baseline_row(next(iter(tables.values())), clusters_file)
        table = pd.concat([table, pd.DataFrame([baseline])], ignore_index=True)
    title = f"Results on the {cfg.world.name} world (size {cfg.training_size}), test split"
    write_csv(table, out_dir / "results.csv")
    markdown = _markdown(table, counts, title)
    verdicts = claim_verdicts(table)
    markdown += _claims_markdown(verdicts)
    lights = [
        row
        for name in cfg.attention_models
        if (row := traffic_light_attention(Path(cfg.evaluation_dir), name)) is not None
    ]
    counterfactuals = [
        row for name in cfg.mask_models
        for row in counterfactual_speed(Path(cfg.evaluation_dir), name)
    ]  # fmt: skip
    markdown += _traffic_light_markdown(lights, counterfactuals)
    markdown += ablation_markdown(Path(cfg.ablation_file))
    markdown += _budget_markdown(budget_rows(runs, Path(cfg.runs_dir)))
    markdown += _discriminator_markdown(discriminator_rows(runs))
    with atomic_path(out_dir / "results.md") as tmp:
        tmp.write_text(markdown)
    written = {"table": str(out_dir / "results.md"), "claims": verdicts, "lights": lights,
               "counterfactuals": counterfactuals}  # fmt: skip
    # closed loop (`semdrive drive`): only where <data_dir>/drive exists
    closed_loop = write_closed_loop(Path(cfg.paths.data_dir) / "drive", out_dir, experiments, table)
    if closed_loop:
        written["closed_loop"] = [str(p) for p in closed_loop]
    tolerance_figure(table, out_dir / "tolerance_bands.png", title)
    written["tolerance_bands"] = str(out_dir / "tolerance_bands.png")
    curves = learning_curves(runs)
    learning_curves_figure(curves, out_dir / "learning_curves.png", title)
    written["learning_curves"] = str(out_dir / "learning_curves.png")
    if tables:
        chapter = chapter_figure(
            tables, list(cfg.chapter_models), cfg.get("chapter"), out_dir / "test_chapter.png"
        )
        written["test_chapter"] = chapter
        for name in cfg.attention_models:
            if name in tables and attention_figure(
                tables[name], name, out_dir / "attention_traffic_light.png"
            ):
                written["attention"] = name
                break
    else:
        placeholder_figure(out_dir / "test_chapter.png", f"no predictions in {cfg.evaluation_dir}")
    if "attention" not in written:
        placeholder_figure(
            out_dir / "attention_traffic_light.png",
            f"no evaluated attention model ({', '.join(cfg.attention_models)})",
        )
    log.info("report: %s", written)
    return {"written": written, "config": OmegaConf.to_container(cfg, resolve=True)}
