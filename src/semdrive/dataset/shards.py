"""The ``shards`` stage: annotated recordings -> WebDataset tar shards, split by route.

Layout under ``out_dir``::

    train/shard-000000.tar ...   val/...   test/...
    stats.json    normalisation statistics (training split only), sample counts
                  per split and subset, skip counts, the sample spec

Shards are reproducible byte for byte (fixed tar metadata, a seeded order) and
appear atomically: the whole output is built in a temporary folder that
replaces ``out_dir`` only when complete, so an interrupted stage leaves no
half-written output.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import webdataset as wds

from semdrive.contracts import SHARD_STATS_FILE
from semdrive.dataset.encoding import feature_layout
from semdrive.dataset.samples import (
    IndexReport,
    SampleAssembler,
    SampleSpec,
    sample_index,
    subset_membership,
)
from semdrive.io import atomic_dir, write_json
from semdrive.layout import DataLayout
from semdrive.recording.reader import list_routes, read_embedded_route
from semdrive.recording.schema import ANNOTATED_FILE

log = logging.getLogger(__name__)
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SplitSpec:
    """Which routes (``"route"``) or chapters (``"route:chapter"``) form the evaluation
    splits; everything else trains. Never frames: neighbouring frames are near-copies."""

    val: tuple[str, ...] = ()
    test: tuple[str, ...] = ()

    def of(self, route: str, chapter: int) -> str:
        for split in ("test", "val"):
            names = getattr(self, split)
            if route in names or f"{route}:{chapter}" in names:
                return split
        return "train"


def select_training_rows(
    membership: pd.DataFrame, positions: np.ndarray, keep_share: Mapping[str, float], seed: int
) -> np.ndarray:
    """Training-set selection by map annotation (the paper's section V).

    ``keep_share`` maps a subset name (or ``other`` for rows in none of them)
    to the share of its samples kept, e.g. ``{other: 0.5}`` halves plain
    straight-road driving and evens the mix with curves, lights and crossings.
    A sample in several subsets uses the largest share among them.
    """
    if not keep_share:
        return positions
    rng = np.random.default_rng(seed)
    named = [s for s in keep_share if s != "other"]
    share = np.zeros(len(positions))
    in_any = np.zeros(len(positions), dtype=bool)
    for name in named:
        member = membership[name].to_numpy()[positions]
        share = np.where(member, np.maximum(share, keep_share[name]), share)
        in_any |= member
    share = np.where(in_any, share, keep_share.get("other", 1.0))
    return positions[rng.random(len(positions)) < share]


def _write_split(
    samples: list[tuple[SampleAssembler, int]], folder: Path, per_shard: int
) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for start in range(0, len(samples), per_shard):
        name = f"shard-{start // per_shard:06d}.tar"
        with wds.TarWriter(
            str(folder / name), encoder=False, mtime=0.0, user="semdrive", group="semdrive"
        ) as writer:
            for assembler, t in samples[start : start + per_shard]:
                writer.write(assembler.assemble(t))
        names.append(name)
    return names


@dataclass
class SamplePlan:
    """Which samples each split holds (assembler + row), before anything is written: the
    one place the split, the sample rules and the training selection are applied, for the
    shards and for the sample index alike."""

    per_split: dict[str, list[tuple[SampleAssembler, int]]]
    routes_of: dict[str, list[str]]
    counts: dict[str, dict[str, int]]
    report: IndexReport


def plan_samples(
    tables: Sequence[pd.DataFrame],
    *,
    recordings_root: Path | str,
    renders_root: Path | str | None,
    spec: SampleSpec,
    splits: SplitSpec,
    subsets: Mapping[str, str],
    training_selection: Mapping[str, float] | None = None,
    seed: int = 0,
) -> SamplePlan:
    """Assign every valid sample of the annotated route tables to its split."""
    per_split: dict[str, list[tuple[SampleAssembler, int]]] = {s: [] for s in SPLITS}
    routes_of: dict[str, list[str]] = {s: [] for s in SPLITS}
    counts: dict[str, dict[str, int]] = {s: {} for s in SPLITS}
    report = IndexReport()
    parts = []
    for table in tables:
        route = str(table["route"].iloc[0])
        split_of_row = np.array([splits.of(route, int(c)) for c in table["chapter"]])
        for split in SPLITS:
            if (split_of_row == split).any():
                parts.append((split, table[split_of_row == split]))
    for split, table in parts:
        table = table.sort_values(["chapter", "frame"], kind="stable").reset_index(drop=True)
        route = str(table["route"].iloc[0])
        positions = sample_index(table, spec, report)
        assembler = SampleAssembler(table, spec, recordings_root, renders_root, subsets)
        if split == "train" and training_selection:
            positions = select_training_rows(
                assembler.membership, positions, training_selection, seed
            )
        per_split[split].extend((assembler, int(t)) for t in positions)
        routes_of[split].append(route)
        for name in assembler.membership:
            member = int(assembler.membership[name].to_numpy()[positions].sum())
            counts[split][name] = counts[split].get(name, 0) + member
    return SamplePlan(per_split, routes_of, counts, report)


def write_shards(
    tables: Sequence[pd.DataFrame],
    out_dir: Path | str,
    *,
    recordings_root: Path | str,
    renders_root: Path | str | None,
    spec: SampleSpec,
    splits: SplitSpec,
    subsets: Mapping[str, str],
    training_selection: Mapping[str, float] | None = None,
    samples_per_shard: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """Write shards for annotated route tables (one table per route); return the stats."""
    started = time.perf_counter()
    plan = plan_samples(
        tables, recordings_root=recordings_root, renders_root=renders_root, spec=spec,
        splits=splits, subsets=subsets, training_selection=training_selection, seed=seed,
    )  # fmt: skip
    per_split, routes_of, counts, report = plan.per_split, plan.routes_of, plan.counts, plan.report
    if not per_split["train"]:
        raise ValueError("the training split has no samples: check the split and the data")
    train_targets = np.stack([a.target(t) for a, t in per_split["train"]])
    rng = np.random.default_rng(seed)
    shard_lists = {}
    with atomic_dir(out_dir) as tmp:
        for split in SPLITS:
            items = per_split[split]
            if split == "train":  # a fixed, seeded order: neighbouring frames spread over shards
                items = [items[i] for i in rng.permutation(len(items))]
            shard_lists[split] = _write_split(items, tmp / split, samples_per_shard)
        names, groups = feature_layout()
        stats = {
            "spec": asdict(spec),
            "seed": seed,
            "splits": {s: sorted(set(routes_of[s])) for s in SPLITS},
            "split_spec": asdict(splits),
            "samples": {s: len(per_split[s]) for s in SPLITS},
            "subset_samples": counts,
            "shards": shard_lists,
            "skipped": dict(report.skipped),
            "normalisation": {
                "steering_deg": {
                    "mean": float(train_targets[:, 0, 0].mean()),
                    "std": float(train_targets[:, 0, 0].std() + 1e-6),
                },
                "speed_kmh": {
                    "mean": float(train_targets[:, 0, 1].mean()),
                    "std": float(train_targets[:, 0, 1].std() + 1e-6),
                },
            },
            "features": {"names": list(names), "groups": groups.tolist()},
            "write_s": round(time.perf_counter() - started, 2),
        }
        write_json(stats, tmp / SHARD_STATS_FILE)
    log.info("shards: %s; %s", stats["samples"], report.summary())
    return stats


def _stage_inputs(cfg: Mapping[str, Any]) -> tuple[list[pd.DataFrame], dict[str, Any]]:
    """The annotated route tables of ``data_dir`` and the planning arguments from the config."""
    data = DataLayout(cfg["paths"]["data_dir"])
    recordings, annotated = data.recordings, data.annotated
    tables = []
    for route_dir in list_routes(recordings):
        table, _ = read_embedded_route(
            annotated / route_dir.name, csv_name=ANNOTATED_FILE, images_root=recordings
        )
        tables.append(table)
    splits = cfg["splits"]
    return tables, {
        "recordings_root": recordings,
        "renders_root": annotated,
        "spec": SampleSpec(int(cfg["history"]), int(cfg["stride"]), tuple(cfg["renders"])),
        "splits": SplitSpec(tuple(splits.get("val") or ()), tuple(splits.get("test") or ())),
        "subsets": dict(cfg["subsets"]),
        "training_selection": dict(cfg.get("training_selection") or {}),
        "seed": int(cfg["seed"]),
    }


def plan_from_config(cfg: Mapping[str, Any]) -> tuple[SamplePlan, SampleSpec]:
    """The shards stage's sample plan for a ``conf/shards.yaml`` config (the sample index)."""
    tables, arguments = _stage_inputs(cfg)
    return plan_samples(tables, **arguments), arguments["spec"]


def shards_stage(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The DVC stage: read every annotated route of ``data_dir`` and write its shards."""
    tables, arguments = _stage_inputs(cfg)
    return write_shards(
        tables,
        DataLayout(cfg["paths"]["data_dir"]).shards,
        samples_per_shard=int(cfg["samples_per_shard"]),
        **arguments,
    )


__all__ = [
    "SamplePlan", "SplitSpec", "plan_from_config", "plan_samples", "select_training_rows",
    "shards_stage", "subset_membership", "write_shards",
]  # fmt: skip
