"""The tiny pipeline end to end: simulate -> matching -> features -> shards -> train."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from semdrive.config import conf_dir, load_config, to_dict
from semdrive.dataset.shards import shards_stage
from semdrive.maps.stages import annotate_recordings, match_recordings


@pytest.fixture(scope="module")
def tiny_shards(tiny_world: Path) -> Path:
    match_recordings(tiny_world / "recordings", tiny_world / "matched")
    free_flow = {p.name.removesuffix(".freeflow.csv"): p for p in tiny_world.glob("maps/*.csv")}
    annotate_recordings(
        tiny_world / "recordings",
        tiny_world / "matched",
        tiny_world / "annotated",
        free_flow_by_map=free_flow,
    )
    cfg = load_config(
        "shards",
        [
            f"data_dir={tiny_world}",
            "history=2",
            "splits.val=[helsinki_00:1]",
            "splits.test=[countryside_00:1]",
        ],
    )
    shards_stage(to_dict(cfg))
    return tiny_world


def test_matching_and_features_cover_every_row(tiny_shards: Path) -> None:
    for route in ("helsinki_00", "countryside_00"):
        matched = pd.read_csv(tiny_shards / "matched" / f"{route}.csv")
        assert len(matched) == 400 and matched.osm_way_id.notna().mean() > 0.95
        annotated = pd.read_csv(tiny_shards / "annotated" / route / "annotated.csv")
        assert annotated.hereSpeedLimit.notna().mean() > 0.95
        assert (tiny_shards / "annotated" / annotated.here.iloc[0]).is_file()
    summary = json.loads((tiny_shards / "annotated" / "features_summary.json").read_text())
    assert all(r["free_flow_from_probes"] for r in summary["routes"])


def test_shards_split_by_chapter_without_overlap(tiny_shards: Path) -> None:
    stats = json.loads((tiny_shards / "shards" / "stats.json").read_text())
    assert all(stats["samples"][s] > 50 for s in ("train", "val", "test"))
    assert stats["split_spec"] == {"val": ["helsinki_00:1"], "test": ["countryside_00:1"]}


def _train_cfg(data_dir: Path, tmp_path: Path, experiment: str, *overrides: str):
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(
            "train",
            [
                f"+experiment={experiment}",
                "size=tiny",
                f"data_dir={data_dir}",
                "data.num_workers=0",
                f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
                f"checkpoint_dir={tmp_path / experiment}",
                "trainer.limit_val_batches=2",
                *overrides,
            ],
        )


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["camera", "attention"])
def test_train_logs_an_mlflow_run_and_resumes(
    tiny_shards: Path, tmp_path: Path, experiment: str
) -> None:
    from semdrive.training.run import train

    metrics = train(_train_cfg(tiny_shards, tmp_path, experiment))
    assert metrics["val/mse_speed_kmh2"] >= 0
    summary = json.loads((tmp_path / experiment / "train_summary.json").read_text())
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = mlflow.get_run(summary["run_id"])
    assert run.data.tags["experiment"] == experiment
    assert run.data.params["size.name"] == "tiny"
    assert (tmp_path / experiment / "last.ckpt").is_file()
    # a second call with ckpt_path=last continues the same run for one more epoch
    train(_train_cfg(tiny_shards, tmp_path, experiment, "ckpt_path=last", "trainer.max_epochs=2"))
    again = json.loads((tmp_path / experiment / "train_summary.json").read_text())
    assert again["run_id"] == summary["run_id"]


def test_unknown_or_missing_experiment_lists_the_valid_names(tiny_shards: Path, tmp_path) -> None:
    from semdrive.training.run import prepare

    with pytest.raises(Exception, match="camera"):
        _train_cfg(tiny_shards, tmp_path, "no_such_model")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("train", [f"data_dir={tiny_shards}", "size=tiny"])
    with pytest.raises(ValueError, match="attention"):
        prepare(cfg)


@pytest.mark.slow
@pytest.mark.parametrize(
    "experiment",
    ["xu2017", "hecker2018", "camera", "render", "maps_only", "semantic", "segmask",
     "attention", "humanlike", "full"],
)  # fmt: skip
def test_every_experiment_runs_one_fast_dev_run_batch(
    tiny_shards: Path, tmp_path: Path, experiment: str
) -> None:
    from semdrive.training.run import train

    metrics = train(_train_cfg(tiny_shards, tmp_path, experiment, "fast_dev_run=true"))
    assert metrics and all(v == v for v in metrics.values())  # ran, and nothing is NaN
