"""The README's one command runs the whole pipeline on the tiny world (`dvc exp run`)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pandas as pd
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def _copy_of_the_repository(dest: Path) -> None:
    """The tracked files (as the working tree has them) in a new git repository."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO, capture_output=True, check=True,
    )  # fmt: skip
    for name in filter(None, listed.stdout.decode().split("\0")):
        source = REPO / name
        if source.is_file():
            target = dest / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(source.read_bytes())
    who = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}  # fmt: skip
    env = {**os.environ, **who}
    for command in (["git", "init", "-q"], ["git", "add", "-A"], ["git", "commit", "-qm", "copy"]):
        subprocess.run(command, cwd=dest, check=True, env=env)


@pytest.mark.slow
def test_one_command_runs_the_whole_pipeline_on_the_tiny_world(tmp_path: Path) -> None:
    repo = tmp_path / "semdrive"
    _copy_of_the_repository(repo)
    env = {**os.environ, "PYTHONPATH": str(repo / "src")}  # the copy's code and conf/
    command = ["dvc", "exp", "run", "-S", "world=tiny", "-S", "seeds=[0]",
               "-S", "experiments=[maps_only]"]  # fmt: skip
    done = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    # every stage ran on the tiny world, into the tiny world's folders
    lock = yaml.safe_load((repo / "dvc.lock").read_text())["stages"]
    expected = {
        "simulate", "matching", "features", "segmentation", "shards", "samples", "perception",
        "clusters", "fit@maps_only", "baseline@gbm_semantic",
        "baseline@gbm_semantic_can", "ablation", "report", "drive@maps_only",
        "drive_reference@human", "drive_reference@sumo",
    }  # fmt: skip
    assert expected <= set(lock)
    assert "world=tiny" in lock["fit@maps_only"]["cmd"]
    assert (repo / "checkpoints/tiny/maps_only/seed0/best.ckpt").is_file()
    assert (repo / "data/tiny/evaluation/maps_only/seed0/training.json").is_file()
    table = pd.read_csv(repo / "reports/tiny/results.csv")
    assert list(table.Model) == [
        "maps_only", "gbm_semantic", "gbm_semantic_t", "gbm_semantic_can",
        "constant (training mean)",
    ]  # fmt: skip
    assert not (repo / "data/embedded").exists()
    _check_closed_loop(repo, env)
    _check_return_to_the_main_job(repo, env)


def _check_return_to_the_main_job(repo: Path, env: dict[str, str]) -> None:
    """`dvc exp run` leaves the workspace on the tiny world; the README's one line back
    (`git checkout params.yaml dvc.lock`) makes `dvc repro` mean the embedded world again."""
    assert yaml.safe_load((repo / "params.yaml").read_text())["world"] == "tiny"
    subprocess.run(["git", "checkout", "params.yaml", "dvc.lock"], cwd=repo, check=True)
    done = subprocess.run(
        ["dvc", "status", "--json"], cwd=repo, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
    to_run = json.loads(done.stdout)
    assert "simulate" in to_run, to_run  # the embedded world's first stage has not run
    deps = json.dumps(to_run["simulate"])
    assert "data/embedded" in deps and "data/tiny" not in deps, deps


def _check_closed_loop(repo: Path, env: dict[str, str]) -> None:
    """The drives of the pipeline: the human replay is perfect, SUMO's driver completes its
    route, the model's drive is scored, and a drive is the same when run again."""
    drives = repo / "data/tiny/drive"
    human = json.loads((drives / "human/metrics.json").read_text())["total"]
    assert human["route_completion_pct"] == 100.0 and human["autonomy_pct"] == 100.0
    infractions = ("collisions_vehicle", "collisions_pedestrian", "red_lights",
                   "lane_departures", "off_road_episodes", "interventions")  # fmt: skip
    assert all(human[k] == 0 for k in infractions), human
    assert json.loads((drives / "sumo/metrics.json").read_text())["total"][
        "route_completion_pct"] == 100.0  # fmt: skip
    model = json.loads((drives / "maps_only/metrics.json").read_text())
    assert model["kind"] == "model" and "countryside_00:1" in model["chapters"]
    assert (drives / "maps_only/drive.mp4").stat().st_size > 0
    assert "closed-loop" in (repo / "reports/tiny/closed_loop.md").read_text().lower()
    again = repo / "again"
    command = ["semdrive", "drive", "+experiment=maps_only", "world=tiny", "seed=0",
               f"drive.out_root={again}", "drive.plots=false"]  # fmt: skip
    done = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    first = pd.read_parquet(drives / "maps_only/steps.parquet")
    pd.testing.assert_frame_equal(first, pd.read_parquet(again / "maps_only/steps.parquet"))
