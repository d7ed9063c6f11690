"""The tiny pipeline end to end: simulate -> matching -> features -> shards -> train."""

from __future__ import annotations

import json
import re
from pathlib import Path

import mlflow
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir

from semdrive.config import conf_dir, load_config, to_dict
from semdrive.dataset.index import samples_stage
from semdrive.dataset.shards import shards_stage
from semdrive.experiment import read_run_id
from semdrive.maps.stages import annotate_recordings, match_recordings
from semdrive.perception.cache import perception_stage
from semdrive.perception.segmentation import SegmentationNet, save_checkpoint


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
    # world=tiny sizes every stage (conf/world/tiny.yaml: pipeline); data_dir is the test's
    tiny = ["world=tiny", f"paths.data_dir={tiny_world}"]
    shards_stage(to_dict(load_config("shards", tiny)))
    samples_stage(to_dict(load_config("samples", tiny)))
    # The perception cache of the cached camera models, from a segmentation network with
    # random weights (plumbing; tests/test_segmentation.py trains real ones).
    torch.manual_seed(0)
    checkpoint = save_checkpoint(SegmentationNet(), tiny_world / "segmentation" / "model.pt")
    perception_stage(
        to_dict(load_config("perception", [*tiny, f"segmentation_checkpoint={checkpoint}"]))
    )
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
                "world=tiny",
                f"paths.data_dir={data_dir}",
                "data.num_workers=0",
                f"logger.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
                f"checkpoint_dir={tmp_path / experiment}",
                f"run_file={tmp_path / 'runs' / experiment}.json",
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

    summary = train(_train_cfg(tiny_shards, tmp_path, experiment))
    assert summary["epochs"] == 1 and summary["sequences"] == 4 * 2  # tiny: 4 batches of 2
    assert summary["best_epoch"] == 0 and summary["best_val_loss"] > 0
    run_file = tmp_path / "runs" / f"{experiment}.json"
    run_id = read_run_id(run_file)
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = mlflow.get_run(run_id)
    assert run.data.tags["experiment"] == experiment
    assert run.data.params["size.name"] == "tiny"
    # the best and the last checkpoint, nothing else; the run's id and times apart
    assert sorted(p.name for p in (tmp_path / experiment).glob("*.ckpt")) == [
        "best.ckpt", "last.ckpt"
    ]  # fmt: skip
    written = json.loads((tmp_path / experiment / "training.json").read_text())
    assert written["history"] == summary["history"] and "run_id" not in written
    # a second call with ckpt_path=last continues the same run for one more epoch
    again = train(
        _train_cfg(tiny_shards, tmp_path, experiment, "ckpt_path=last", "trainer.max_epochs=2")
    )
    assert read_run_id(run_file) == run_id
    assert again["epochs"] == 2 and [h["epoch"] for h in again["history"]] == [0, 1]
    assert again["sequences"] == 2 * 4 * 2


def test_unknown_or_missing_experiment_lists_the_valid_names(tiny_shards: Path, tmp_path) -> None:
    from semdrive.experiment import prepare

    with pytest.raises(Exception, match="camera"):
        _train_cfg(tiny_shards, tmp_path, "no_such_model")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("train", [f"paths.data_dir={tiny_shards}", "world=tiny"])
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

    summary = train(_train_cfg(tiny_shards, tmp_path, experiment, "fast_dev_run=true"))
    assert summary["sequences"] == 2  # one batch of 2 ran
    assert all(v == v for row in summary["history"] for v in row.values())  # nothing is NaN


@pytest.fixture(scope="module")
def evaluated(tiny_shards: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """camera and attention trained, the drivelet clusters fitted, both models evaluated."""
    from semdrive.evaluation.run import fit_clusters

    tmp = tmp_path_factory.mktemp("evaluated")
    clusters = tmp / "clusters.json"
    info = fit_clusters(
        load_config(
            "clusters",
            ["world=tiny", f"paths.data_dir={tiny_shards}", f"out_file={clusters}"],
        )
    )
    from semdrive.evaluation.fit import fit_experiment

    tracking_uri = f"sqlite:///{tmp / 'mlflow.db'}"
    common = [
        f"paths.data_dir={tiny_shards}", "data.num_workers=0",
        f"logger.tracking_uri={tracking_uri}",
        f"checkpoint_dir={tmp}/checkpoints/${{experiment.name}}/seed${{seed}}",
        f"run_file={tmp}/runs/${{experiment.name}}/seed${{seed}}.json",
        "trainer.limit_val_batches=2",
    ]  # fmt: skip
    evaluation = [
        f"evaluation.clusters={clusters}",
        f"evaluation.out_dir={tmp}/eval/${{experiment.name}}/seed${{seed}}",
    ]
    metrics, fitted = {}, {}
    # camera: two seeds in two worker processes; attention: one seed, in this process
    for experiment, seeds, workers in (("camera", "[0,1]", 2), ("attention", "[0]", 1)):
        fitted[experiment] = fit_experiment(
            load_config(
                "fit",
                [f"experiment_name={experiment}", "world=tiny", f"seeds={seeds}",
                 f"workers={workers}", f"overrides={json.dumps(common)}",
                 f"evaluate_overrides={json.dumps(evaluation)}"],
                resolve=False,  # as `semdrive fit`: the runs' configs resolve the overrides
            )
        )  # fmt: skip
        metrics[experiment] = fitted[experiment]["seed0"]["metrics"]
    from semdrive.evaluation.baseline import run_baseline  # the non-neural row

    for name, can_speed, last_step_only in (
        ("gbm_semantic", False, False), ("gbm_semantic_t", False, True),
        ("gbm_semantic_can", True, False),
    ):  # fmt: skip
        metrics[name] = run_baseline(
            load_config(
                "baseline",
                [
                    "world=tiny",
                    f"paths.data_dir={tiny_shards}",
                    f"name={name}",
                    f"can_speed={can_speed}",
                    f"last_step_only={last_step_only}",
                    f"out_dir={tmp / 'eval' / name}",
                    f"evaluation.clusters={clusters}",
                    f"logger.tracking_uri={tracking_uri}",
                    f"run_file={tmp / 'runs' / name}.json",
                    "train_every_n_frames=1",
                    "gbm.max_iter=20",
                    "gbm.early_stopping=false",
                ],
            )
        )
    return {
        "dir": tmp,
        "metrics": metrics,
        "fitted": fitted,
        "clusters": info,
        "tracking_uri": tracking_uri,
    }


@pytest.mark.slow
def test_evaluate_scores_subsets_and_logs_them_to_the_training_run(
    tiny_shards: Path, evaluated: dict
) -> None:
    stats = json.loads((tiny_shards / "shards" / "stats.json").read_text())
    assert evaluated["clusters"]["drivelets"] > 4
    for experiment, metrics in evaluated["metrics"].items():
        folder = evaluated["dir"] / "eval" / experiment
        folder = folder if experiment.startswith("gbm_") else folder / "seed0"
        table = pd.read_parquet(folder / "predictions.parquet")
        # one sample in two of the test split, every subset counted from the table
        assert (
            len(table)
            == metrics["S"]["samples"]
            == pytest.approx(stats["samples"]["test"] / 2, abs=3)
        )
        for subset in ("A", "B", "C"):
            assert metrics[subset]["samples"] == int(table[f"in_{subset}"].sum())
        assert metrics["S"]["A_v_kmh2"] == pytest.approx(
            ((table.pred_speed_kmh_1s - table.human_speed_kmh_1s) ** 2).mean()
        )
        assert 0 <= metrics["S"]["H_percent"] <= 100
        assert (table.filter(like="attention_").shape[1] == 19) == (experiment == "attention")
        written = json.loads((folder / "metrics.json").read_text())
        assert written == json.loads(json.dumps(metrics))
        name = experiment if experiment.startswith("gbm_") else f"{experiment}/seed0"
        info = json.loads((evaluated["dir"] / "runs" / f"{name}.json").read_text())
        run_id = info.get("mlflow_run_id") or info["evaluation"]["mlflow_run_id"]
        if not experiment.startswith("gbm_"):  # a network: into the run its training wrote
            assert run_id == info["run_id"]
            assert info["evaluation"]["checkpoint"].endswith("best.ckpt")
            training = json.loads((folder / "training.json").read_text())
            assert training["experiment"] == experiment and training["epochs"] == 1
        mlflow.set_tracking_uri(evaluated["tracking_uri"])
        logged = mlflow.get_run(run_id).data.metrics
        assert logged["test/S/A_v_kmh2"] == pytest.approx(metrics["S"]["A_v_kmh2"])
        assert logged["test/S/samples"] == len(table)


@pytest.mark.slow
def test_report_rebuilds_table_two_and_the_figures(tiny_shards: Path, evaluated: dict) -> None:
    from semdrive.evaluation.report import build_report, evaluated_runs, learning_curves

    out = evaluated["dir"] / "report"
    build_report(
        load_config(
            "report",
            [
                "world=tiny",
                f"paths.data_dir={tiny_shards}",
                f"out_dir={out}",
                f"evaluation_dir={evaluated['dir'] / 'eval'}",
                f"clusters={evaluated['dir'] / 'clusters.json'}",
                f"runs_dir={evaluated['dir'] / 'runs'}",
            ],
        )
    )
    table = pd.read_csv(out / "results.csv")
    # conf/report.yaml's order, then the constant prediction of the training mean
    assert list(table.Model) == [
        "camera", "attention", "gbm_semantic", "gbm_semantic_t", "gbm_semantic_can",
        "constant (training mean)",
    ]  # fmt: skip
    predictions = pd.read_parquet(evaluated["dir"] / "eval/camera/seed0/predictions.parquet")
    mean_kmh = json.loads((evaluated["dir"] / "clusters.json").read_text())["mean"][1]
    constant = table.set_index("Model").loc["constant (training mean)"]
    assert constant["S A_v ↓"] == pytest.approx(
        ((predictions.human_speed_kmh_1s - mean_kmh) ** 2).mean(), rel=1e-6
    )
    camera = table.set_index("Model").loc["camera"]  # the mean and std of its two seeds
    seeds = [
        evaluated["fitted"]["camera"][s]["metrics"]["S"]["A_v_kmh2"] for s in ("seed0", "seed1")
    ]
    assert camera["Seeds"] == 2 and seeds[0] != seeds[1]
    assert camera["S A_v ↓"] == pytest.approx(sum(seeds) / 2)
    assert camera["S A_v ↓ ±"] == pytest.approx(abs(seeds[0] - seeds[1]) / 2**0.5)
    assert table.set_index("Model").loc["attention", "Attention"] == "✓"
    gbm = table.set_index("Model").loc["gbm_semantic"]  # parts from its run's tag
    assert gbm["SemMap"] == "✓" and not isinstance(gbm["Camera"], str)  # empty cell: NaN
    assert gbm["S A_v ↓"] == pytest.approx(evaluated["metrics"]["gbm_semantic"]["S"]["A_v_kmh2"])
    markdown = (out / "results.md").read_text()
    assert re.search(r"\| camera +\| 1 +\| ✓ ", markdown)
    # the attention model's traffic-light weight near and away from lights, per seed
    assert re.search(r"## Attention near traffic lights[\s\S]*\| attention \| (nan|-?\d)", markdown)
    # learning curves: loss per epoch against the sequences seen (tiny: 1 epoch x 4 x 2)
    runs = evaluated_runs(evaluated["dir"] / "eval", ["camera"])
    curves = learning_curves(runs)["camera"][0]  # its first seed
    assert curves["train"][0].tolist() == [8.0] and curves["val"][0].tolist() == [8.0]
    # every model's budget, under the same rule
    assert re.search(r"## Training budgets[\s\S]*\| camera +\| 2 +\| 1/1 ", markdown)
    assert all(v > 0 for split in ("train", "val") for v in curves[split][1])
    figures = ("tolerance_bands.png", "test_chapter.png", "attention_traffic_light.png")
    for figure in (*figures, "learning_curves.png"):
        assert (out / figure).stat().st_size > 5_000  # a drawn PNG, not an empty file


@pytest.mark.slow
def test_ablation_ranks_the_six_feature_groups(tiny_shards: Path, evaluated: dict) -> None:
    from semdrive.evaluation.ablation import run_ablation

    out = evaluated["dir"] / "ablation"
    cfg = load_config("ablation", ["world=tiny", f"paths.data_dir={tiny_shards}", f"out_dir={out}"])
    cfg.overrides = [
        "data.num_workers=0",
        "trainer.limit_val_batches=1",
        f"logger.tracking_uri={evaluated['tracking_uri']}",
    ]
    cfg.workers = 1  # the pool itself: the fit test
    cfg.evaluate_overrides = [
        f"evaluation.clusters={evaluated['dir']}/clusters.json",
    ]
    summary = run_ablation(cfg)
    for signal in ("steering", "speed"):
        assert sorted(r["group"] for r in summary["ranking"][signal]) == [1, 2, 3, 4, 5, 6]
        increases = [r["increase"] for r in summary["ranking"][signal]]
        assert increases == sorted(increases, reverse=True)
    assert json.loads((out / "ablation.json").read_text())["ranking_text"]
    assert summary["runs"]["drop_3"]["dropped_group"] == 3


def test_gradient_boosting_baseline_scores_the_test_split_like_a_model(
    tiny_shards: Path, evaluated: dict
) -> None:
    out = evaluated["dir"] / "eval" / "gbm_semantic"
    table = pd.read_parquet(out / "predictions.parquet")
    camera = pd.read_parquet(evaluated["dir"] / "eval/camera/seed0/predictions.parquet")
    # the same test samples as the networks, and the metrics recomputed from the table
    assert table[["route", "chapter", "frame"]].equals(camera[["route", "chapter", "frame"]])
    mse = ((table.pred_steering_deg_1s - table.human_steering_deg_1s) ** 2).mean()
    assert evaluated["metrics"]["gbm_semantic"]["S"]["A_delta_deg2"] == pytest.approx(mse)
    runs = evaluated["dir"] / "runs"
    run_id = json.loads((runs / "gbm_semantic.json").read_text())["mlflow_run_id"]
    run = mlflow.MlflowClient(evaluated["tracking_uri"]).get_run(run_id)
    assert run.data.tags["experiment"] == "gbm_semantic" and run.data.tags["size"] == "tiny"
    assert run.data.metrics["test/S/A_delta_deg2"] == pytest.approx(mse)
    # the upper reference: one input more, the CAN speed at t
    can = json.loads((runs / "gbm_semantic_can.json").read_text())
    can_run = mlflow.MlflowClient(evaluated["tracking_uri"]).get_run(can["mlflow_run_id"])
    width = int(run.data.params["feature_width"])
    assert int(can_run.data.params["feature_width"]) == width + 1
    assert can_run.data.params["can_speed"] == "True" and run.data.params["can_speed"] == "False"
    # like the networks' semantic branch: n_t at t only, a K-th of the width
    at_t = json.loads((runs / "gbm_semantic_t.json").read_text())
    at_t_run = mlflow.MlflowClient(evaluated["tracking_uri"]).get_run(at_t["mlflow_run_id"])
    history = int(load_config("baseline", ["world=tiny"]).world.pipeline.history)
    assert history > 1 and int(at_t_run.data.params["feature_width"]) * history == width
    assert "an input no network has" in can_run.data.tags["paper_model_id"]


def test_dvc_pipeline_fits_every_experiment() -> None:
    """dvc.yaml's matrix stages follow params.yaml (the names `dvc repro` runs)."""
    import subprocess

    import yaml

    repo = Path(__file__).resolve().parents[1]
    params = yaml.safe_load((repo / "params.yaml").read_text())
    listed = subprocess.run(
        ["dvc", "stage", "list", "--name-only"], cwd=repo, capture_output=True, text=True
    )
    assert listed.returncode == 0, listed.stderr
    stages = set(listed.stdout.split())
    # one stage per experiment (its seeds inside: `params: [seeds]`)
    assert {f"fit@{experiment}" for experiment in params["experiments"]} <= stages
    assert {"simulate", "clusters", "ablation", "report"} <= stages
    assert {"baseline@gbm_semantic", "baseline@gbm_semantic_can"} <= stages
