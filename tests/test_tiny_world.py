"""The README's one command runs the whole pipeline on the tiny world (`dvc exp run`)."""

from __future__ import annotations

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
        "train@maps_only-0", "clusters", "evaluate@maps_only-0", "baseline@gbm_semantic",
        "baseline@gbm_semantic_can", "ablation", "report",
    }  # fmt: skip
    assert expected <= set(lock)
    assert "world=tiny" in lock["train@maps_only-0"]["cmd"]
    assert (repo / "checkpoints/tiny/maps_only/seed0/last.ckpt").is_file()
    table = pd.read_csv(repo / "reports/tiny/results.csv")
    assert list(table.Model) == [
        "maps_only", "gbm_semantic", "gbm_semantic_can", "constant (training mean)"
    ]  # fmt: skip
    assert not (repo / "data/embedded").exists()
