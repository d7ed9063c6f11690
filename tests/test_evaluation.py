"""Evaluation metrics on small prediction tables made here (the pipeline test runs them on
real model output)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from semdrive.evaluation.ablation import rank_groups
from semdrive.evaluation.drivelets import DriveletClusters, drivelet_columns, drivelets
from semdrive.evaluation.metrics import (
    evaluation_metrics,
    flat_metrics,
    human_likeness,
    human_likeness_forecast,
    per_step_windows,
    tolerance_bands,
)
from semdrive.evaluation.report import EvaluatedRun, counterfactual_speed, traffic_light_attention

MEAN, STD = np.array([0.0, 30.0]), np.array([60.0, 25.0])


def table_of(human: np.ndarray, pred: np.ndarray, **columns: object) -> pd.DataFrame:
    """A predictions table from (N, 3, 2) drivelets plus extra columns."""
    frame = pd.DataFrame(human.reshape(len(human), -1), columns=drivelet_columns("human"))
    frame[drivelet_columns("pred")] = pred.reshape(len(pred), -1)
    for name, values in columns.items():
        frame[name] = values
    return frame


def human_drivelets(n: int = 400, seed: int = 0) -> np.ndarray:
    """Drivelets of a few manoeuvres (standing, cruising, turning) with noise."""
    rng = np.random.default_rng(seed)
    kinds = np.array([[0, 0], [0, 50], [300, 15], [-300, 15], [0, 80]], float)
    base = kinds[rng.integers(len(kinds), size=n)]
    return base[:, None, :] + rng.normal(0, [5, 2], size=(n, 3, 2))


def test_accuracy_is_the_mse_at_one_second_per_subset() -> None:
    human = np.zeros((4, 3, 2))
    pred = human.copy()
    pred[:, 0, 0] = [1, 2, 3, 4]  # steering errors at t+1 s
    pred[:, 0, 1] = [0, 0, 2, 2]  # speed errors
    pred[:, 2, :] = 100  # later horizons do not enter A_delta / A_v
    table = table_of(
        human, pred, in_S=True, in_A=[True, True, False, False], in_B=False,
        distance_to_crosswalk_m=np.nan, distance_to_traffic_light_m=np.nan,
        distance_to_yield_sign_m=np.nan,
    )  # fmt: skip
    metrics = evaluation_metrics(table, clusters=None)
    assert metrics["S"] == {"A_delta_deg2": 7.5, "A_v_kmh2": 2.0, "samples": 4}
    assert metrics["A"] == {"A_delta_deg2": 2.5, "A_v_kmh2": 0.0, "samples": 2}
    assert metrics["B"]["samples"] == 0 and np.isnan(metrics["B"]["A_v_kmh2"])
    flat = flat_metrics(metrics)
    assert flat["test/S/A_v_kmh2"] == 2.0 and "test/B/A_v_kmh2" not in flat  # NaN dropped


def test_tolerance_band_counts_speeds_within_one_metre_per_second_near_features() -> None:
    human = np.zeros((5, 3, 2))
    pred = human.copy()
    pred[:, 0, 1] = [0.0, 3.5, 3.7, -1.0, 50.0]  # km/h; 1 m/s = 3.6 km/h
    table = table_of(
        human, pred,
        distance_to_traffic_light_m=[10, 79, 79.9, 200, np.nan],
        distance_to_crosswalk_m=np.nan,
        distance_to_yield_sign_m=[0, 0, 0, 0, 0],
    )  # fmt: skip
    bands = tolerance_bands(table)
    assert bands["near_traffic_light"] == {
        "speed_within_1mps_percent": pytest.approx(200 / 3),  # 3.7 km/h is outside the band
        "samples": 3,
    }
    assert bands["near_yield_sign"] == {"speed_within_1mps_percent": 60.0, "samples": 5}
    assert bands["near_crosswalk"]["samples"] == 0
    assert np.isnan(bands["near_crosswalk"]["speed_within_1mps_percent"])


def test_clusters_round_trip_and_score_the_human_as_fully_human_like(tmp_path) -> None:
    human = human_drivelets()
    clusters = DriveletClusters.fit(human, MEAN, STD, n_clusters=5, seed=0, split="test")
    clusters.save(tmp_path / "clusters.json")
    loaded = DriveletClusters.load(tmp_path / "clusters.json")
    np.testing.assert_allclose(loaded.centres, clusters.centres)
    assert loaded.info["drivelets"] == 400 and loaded.info["split"] == "test"
    table = table_of(human, human)
    assert human_likeness_forecast(table, loaded) == 100.0
    # a model that always predicts standing still matches only the standing windows
    standing = np.zeros_like(human)
    still = table_of(human, standing)
    share_standing = 100 * np.mean(np.abs(human[:, 0, 1]) < 10)
    assert human_likeness_forecast(still, loaded) == pytest.approx(share_standing, abs=1.0)
    # the same windows clustered once: a second fit with another seed does not change H much,
    # but H is always computed against the stored centres
    assert (loaded.assign(drivelets(table, "human")) == clusters.assign(human)).all()


def test_paper_h_reads_the_models_one_second_predictions_of_consecutive_steps() -> None:
    """The paper's H: the model's window is its t+1 s prediction at t, t+1 and t+2 s, so a
    model exact at 1 s but wrong further ahead is fully human-like there and not in the
    forecast reading; windows that run past the chapter's end are left out."""
    rng = np.random.default_rng(1)
    kinds = np.array([[0, 0], [0, 50], [300, 15], [-300, 15], [0, 80]], float)
    n = 60  # seconds of one chapter, one sample per second
    series = kinds[rng.integers(len(kinds), size=n + 3)] + rng.normal(0, [5, 2], (n + 3, 2))
    human = np.stack([series[i + 1 : i + 4] for i in range(n)])  # t+1..t+3 s of sample i
    pred = human.copy()
    pred[:, 1:, :] = human[rng.permutation(n), 1:, :]  # t+2, t+3 s of other windows
    table = table_of(human, pred, route="r", chapter=0, frame=np.arange(n) * 10)
    clusters = DriveletClusters.fit(human, MEAN, STD, n_clusters=5, seed=0)
    human_windows, model_windows = per_step_windows(table)
    assert len(human_windows) == n - 2  # the last two samples have no 2 s later sample
    np.testing.assert_allclose(model_windows, human_windows)
    assert human_likeness(table, clusters) == 100.0
    assert human_likeness_forecast(table, clusters) < 90.0
    # a gap in the samples (a frame 1 s later missing) drops the windows that need it
    gappy = table.drop(index=[30]).reset_index(drop=True)
    assert len(per_step_windows(gappy)[0]) == n - 2 - 3


def test_clusters_refuse_too_few_drivelets_and_skip_non_finite_ones() -> None:
    human = human_drivelets(30)
    with pytest.raises(ValueError, match="cannot make 50 clusters"):
        DriveletClusters.fit(human, MEAN, STD, n_clusters=50)
    human[0, 1, 1] = np.nan
    clusters = DriveletClusters.fit(human, MEAN, STD, n_clusters=3)
    assert clusters.info["skipped_not_finite"] == 1
    assert clusters.assign(human)[0] == -1
    with pytest.raises(FileNotFoundError, match="semdrive clusters"):
        DriveletClusters.load("/nonexistent/clusters.json")


def test_ablation_ranks_groups_by_the_error_growth_without_them() -> None:
    def run(a_v: float) -> dict:
        return {"S": {"A_v_kmh2": a_v, "A_delta_deg2": 1.0}}

    results = {"all": run(10.0), **{f"drop_{g}": run(10.0 + g % 3) for g in range(1, 7)}}
    ranking = rank_groups(results, "A_v_kmh2")
    assert [r["group"] for r in ranking] == [2, 5, 1, 4, 3, 6]
    assert ranking[0]["increase"] == 2.0 and ranking[-1]["increase"] == 0.0


def test_gradient_boosting_driver_learns_a_function_of_the_map_vector() -> None:
    from semdrive.evaluation.baseline import GradientBoostingDriver

    rng = np.random.default_rng(0)
    x = rng.normal(size=(1200, 6))
    drivelets = np.stack(
        [np.stack([40 * np.tanh(x[:, 0]) * h, 30 + 5 * x[:, 1] + h], axis=1) for h in (1, 2, 3)],
        axis=1,
    )  # (N, 3 horizons, steering and speed)
    driver = GradientBoostingDriver(max_iter=60, random_state=0).fit(x[:900], drivelets[:900])
    predicted = driver.predict(x[900:])
    assert predicted.shape == (300, 3, 2)
    error = ((predicted - drivelets[900:]) ** 2).mean(axis=0)
    spread = drivelets[900:].var(axis=0)
    assert (error < 0.1 * spread).all()  # explains over 90 % of every target's variance


def _run(name: str, seed: int, metrics: dict[str, float], parts: dict) -> EvaluatedRun:
    """What the report reads of one evaluated seed (metrics.json and training.json)."""
    training = {"seed": seed, "paper_model_id": "1", "model_parts": parts}
    return EvaluatedRun(name, str(seed), metrics, training, Path(f"{name}/seed{seed}"))


def test_table_two_reports_the_mean_and_spread_over_seeds() -> None:
    from semdrive.evaluation.report import _markdown, results_table

    parts = {"camera": True, "render": "here", "human_like": False}
    seeds = [
        _run("camera", s, {"test/S/A_delta_deg2": v, "test/S/H_percent": 40.0}, parts)
        for s, v in enumerate([10.0, 12.0, 14.0])
    ]
    single = [_run("gbm_semantic", 0, {"test/S/A_delta_deg2": 9.0}, {"semantic_map": True})]
    table = results_table({"camera": seeds, "gbm_semantic": single, "render": []})
    rows = table.set_index("Model")
    assert list(rows.index) == ["camera", "gbm_semantic"]  # no runs: left out
    assert rows.at["camera", "S A_δ ↓"] == pytest.approx(12.0)
    assert rows.at["camera", "S A_δ ↓ ±"] == pytest.approx(2.0)  # sample std over 3 seeds
    assert rows.at["camera", "Seeds"] == 3
    assert pd.isna(rows.at["gbm_semantic", "S A_δ ↓ ±"])  # one seed: no spread
    assert rows.at["gbm_semantic", "SemMap"] == "✓" and rows.at["gbm_semantic", "Camera"] == ""
    assert rows.at["camera", "Camera"] == "✓" and rows.at["camera", "Render"] == "H"
    assert rows.at["camera", "Hu-like"] == "" and rows.at["camera", "SemMap"] == ""
    markdown = _markdown(table, {"S": 10}, "t")
    assert "| 12 ± 2 " in markdown and "| 9 " in markdown


def test_claims_are_judged_by_welchs_t_test_over_the_seeds() -> None:
    from scipy.stats import ttest_ind

    from semdrive.evaluation.report import claim_verdicts, welch

    def row(model: str, a_delta: float, spread: float, h: float = 30.0, seeds: int = 3) -> dict:
        return {"Model": model, "Seeds": seeds, "S A_δ ↓": a_delta, "S A_δ ↓ ±": spread,
                "S A_v ↓": 100.0, "S A_v ↓ ±": None, "S H ↑": h, "S H ↑ ±": 1.0}  # fmt: skip

    table = pd.DataFrame(
        [row("camera", 1000.0, 30.0), row("semantic", 900.0, 40.0, h=30.0),
         row("full", 960.0, 10.0), row("humanlike", 980.0, 5.0, h=31.0)]
    )  # fmt: skip
    verdicts = {v["claim"]: v for v in claim_verdicts(table)}
    steering = verdicts["maps improve steering over the camera only"]
    assert steering["models"] == "semantic vs camera" and steering["seeds"] == "3 vs 3"
    assert steering["improvement"] == pytest.approx(100.0)
    assert steering["p"] < 0.05 and steering["verdict"] == "holds"
    assert steering["ci_low"] > 0 and steering["ci_low"] < 100.0 < steering["ci_high"]
    assert verdicts["maps improve speed over the camera only"]["verdict"] == "one seed: no test"
    gan = verdicts["the GAN raises human-likeness"]
    assert gan["improvement"] == pytest.approx(1.0) and gan["verdict"] == "undecided"
    table.loc[table.Model == "humanlike", "S H ↑"] = 25.0
    gan = {v["claim"]: v for v in claim_verdicts(table)}["the GAN raises human-likeness"]
    assert gan["verdict"] == "opposite" and gan["ci_high"] < 0
    # the test from the seeds' summary equals scipy's on the seeds themselves
    a, b = np.array([1.0, 2.0, 4.0, 3.5, 2.2]), np.array([0.5, 0.1, 1.9])
    p, low, high = welch(a.mean(), a.std(ddof=1), 5, b.mean(), b.std(ddof=1), 3)
    exact = ttest_ind(a, b, equal_var=False)
    assert p == pytest.approx(exact.pvalue)
    ci = exact.confidence_interval(0.95)
    assert (low, high) == pytest.approx((ci.low, ci.high))
    # a metric a small world could not measure (no samples) gives no verdict, not an error
    table.loc[table.Model == "camera", "S A_δ ↓"] = None
    claims = {v["claim"] for v in claim_verdicts(table)}
    assert "maps improve steering over the camera only" not in claims
    assert "the GAN raises human-likeness" in claims


def test_the_upper_reference_adds_the_can_speed_at_t() -> None:
    import torch

    from semdrive.evaluation.baseline import _samples

    batch = {
        "features": torch.arange(12, dtype=torch.float32).reshape(2, 2, 3),  # B=2, K=2, F=3
        "target_raw": torch.zeros(2, 3, 2),
        "meta": [{"current": [5.0, 31.0]}, {"current": [-2.0, 47.5]}],
    }
    x, y, metas = _samples([batch])
    x_can, _, _ = _samples([batch], can_speed=True)
    assert x.shape == (2, 6) and y.shape == (2, 3, 2) and len(metas) == 2
    assert x_can.shape == (2, 7) and x_can[:, -1].tolist() == [31.0, 47.5]
    assert (x_can[:, :6] == x).all()


def test_the_gan_discriminator_section_reads_each_epochs_held_out_accuracy() -> None:
    from semdrive.evaluation.report import EvaluatedRun, discriminator_rows

    def run(seed: str, accuracies: list[float]) -> EvaluatedRun:
        history = [{"epoch": k, "val_loss": 0.3, "val_d_accuracy": a}
                   for k, a in enumerate(accuracies)]  # fmt: skip
        return EvaluatedRun("humanlike", seed, {}, {"history": history}, Path("."))

    runs = {
        "humanlike": [run("0", [0.6, 0.7, 0.8]), run("1", [0.5, 0.9])],
        "semantic": [EvaluatedRun("semantic", "0", {}, {"history": [{"epoch": 0}]}, Path("."))],
    }
    rows = discriminator_rows(runs)
    assert [(r["seed"], r["val accuracy per epoch"], r["within 0.55-0.85"]) for r in rows] == [
        ("0", "0.60 0.70 0.80", "yes"), ("1", "0.50 0.90", "no")
    ]  # fmt: skip


def test_attention_probes_read_magnitudes_and_counterfactual_speed_changes(tmp_path) -> None:
    """A model that attends to lights with a negative weight near them and slows only near
    them without the light's mask: the magnitude probe and the counterfactual both see it;
    a model whose speed does not depend on the mask changes nothing."""
    rng = np.random.default_rng(0)
    n = 200
    distance = np.where(np.arange(n) < 80, 20.0, np.nan)  # 80 samples within 30 m of a light
    for seed in range(2):
        table = pd.DataFrame({
            "distance_to_traffic_light_m": distance,
            "distance_to_crosswalk_m": np.full(n, np.nan),
            "pred_speed_kmh_1s": np.full(n, 30.0),
            "attention_traffic_light": np.where(np.isfinite(distance), -0.8, 0.1)
            + rng.normal(0, 0.01, n),
        })  # fmt: skip
        table["pred_speed_kmh_1s_without_traffic_light"] = np.where(
            np.isfinite(distance), 40.0, 30.5
        )
        table["pred_speed_kmh_1s_without_person"] = table["pred_speed_kmh_1s"]
        folder = tmp_path / "attention" / f"seed{seed}"
        folder.mkdir(parents=True)
        table.to_parquet(folder / "predictions.parquet")
    light = traffic_light_attention(tmp_path, "attention")
    assert light["near"] == pytest.approx(0.8, abs=0.01) and light["away"] == pytest.approx(
        0.1, abs=0.01
    )
    assert light["near_signed"] == pytest.approx(-0.8, abs=0.01)
    assert light["larger_near_in_seeds"] == 2 and light["near_samples"] == 80
    rows = {r["probe"]: r for r in counterfactual_speed(tmp_path, "attention")}
    assert rows["traffic_light"]["near"] == pytest.approx(10.0)
    assert rows["traffic_light"]["away"] == pytest.approx(0.5)
    assert rows["person"]["near"] != rows["person"]["near"]  # no crosswalk near: NaN
    assert rows["person"]["away"] == 0.0
    assert counterfactual_speed(tmp_path, "segmask") == []  # no predictions: no row
