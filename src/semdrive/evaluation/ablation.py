"""Feature-group ablation (paper, section V-C "Late-Fusion"): what each of Table I's six
groups of semantic map features contributes to steering and to speed accuracy.

The ablation model reads the semantic map vector n_t alone (experiment ``semantic_only``),
so that no camera or render carries the same information. It is trained once with all
groups and once with each group removed (read as zeros, ``data.drop_feature_groups``), each
run scored on the test split like any experiment. A group's contribution is how much the
test MSE grows without it; the ranking orders the groups by that growth, largest first.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from semdrive.evaluation.fit import RunJob, run_jobs, with_threads
from semdrive.io import write_json

log = logging.getLogger(__name__)
GROUPS = (1, 2, 3, 4, 5, 6)
GROUP_NAMES = {
    1: "distances to intersection, light, crosswalk, yield sign",
    2: "speed limit and free-flow speed",
    3: "curvature",
    4: "turn number",
    5: "headings of the current and the other roads at the next intersection",
    6: "road headings 1-50 m ahead",
}


def _job(cfg: DictConfig, dropped: int | None) -> RunJob:
    """One ablation run: ``cfg.experiment`` without group ``dropped`` (``None``: with all)."""
    name = "all" if dropped is None else f"drop_{dropped}"
    run_dir = Path(cfg.out_dir) / name
    overrides = (
        f"+experiment={cfg.experiment}",
        f"world={cfg.world.name}",
        f"size={cfg.training_size}",
        f"paths.data_dir={cfg.paths.data_dir}",
        f"checkpoint_dir={run_dir}/checkpoint",
        f"run_file={cfg.runs_dir}/{name}.json",
        f"data.drop_feature_groups=[{'' if dropped is None else dropped}]",
        f"logger.run_name=ablation_{name}",
        f"+logger.tags.ablation_dropped_group={'none' if dropped is None else dropped}",
        *(cfg.get("overrides") or []),
    )
    evaluate = (f"evaluation.out_dir={run_dir}/evaluation", *(cfg.get("evaluate_overrides") or []))
    return RunJob(name, overrides, evaluate)


def rank_groups(results: dict[str, dict[str, Any]], metric: str) -> list[dict[str, Any]]:
    """Groups by the growth of ``metric`` on S when dropped, largest first."""
    base = results["all"]["S"][metric]
    rows = [
        {
            "group": g,
            "name": GROUP_NAMES[g],
            "without": results[f"drop_{g}"]["S"][metric],
            "increase": results[f"drop_{g}"]["S"][metric] - base,
        }
        for g in GROUPS
        if f"drop_{g}" in results
    ]
    return sorted(rows, key=lambda r: -r["increase"])


def run_ablation(cfg: DictConfig) -> dict[str, Any]:
    """Train and score the ablation runs; write ``<out_dir>/ablation.json``."""
    jobs = [_job(cfg, dropped) for dropped in (None, *GROUPS)]
    workers = int(cfg.workers)
    runs = run_jobs(with_threads(jobs, workers), workers)
    results = {
        name: {"S": run["metrics"]["S"], "dropped_group": None if name == "all" else int(name[5:])}
        for name, run in runs.items()
    }
    summary = {
        "experiment": cfg.experiment,
        "runs": results,
        "ranking": {
            "steering": rank_groups(results, "A_delta_deg2"),
            "speed": rank_groups(results, "A_v_kmh2"),
        },
    }
    summary["ranking_text"] = {
        signal: " > ".join(str(r["group"]) for r in rows)
        for signal, rows in summary["ranking"].items()
    }
    write_json(summary, Path(cfg.out_dir) / "ablation.json")
    log.info("feature-group ranking: %s", summary["ranking_text"])
    return summary
