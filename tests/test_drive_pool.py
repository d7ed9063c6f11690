"""A drive worker that dies (as libsumo's segfault kills it) costs its chapter one attempt, not
the stage: :func:`semdrive.driving.pool.run_isolated` on its own, then the drive stage on the
tiny world with a worker killed in the middle of a chapter (``drive.fault_injection``)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from semdrive.driving.pool import run_isolated

# The pool's workers import this module for ``_job``: torch, pandas and the stage are
# imported inside the tests that need them, so that a worker starts in a fraction of a second.


def _job(job: tuple[str, int], attempt: int) -> int:
    """``(mode, value)``: ``die_once`` dies on attempt 1, ``die`` on every attempt, ``raise``
    raises; each returns ``value * 10`` where it lives (run in the pool's worker processes)."""
    mode, value = job
    if mode == "die" or (mode == "die_once" and attempt == 1):
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "raise":
        raise ValueError(f"job {value} is buggy")
    return value * 10


def test_a_worker_killed_once_is_retried_and_the_others_are_not_charged() -> None:
    jobs = [("ok", 1), ("die_once", 2), ("ok", 3), ("ok", 4)]
    outcomes = run_isolated(_job, jobs, ["a", "b", "c", "d"], workers=2)
    assert list(outcomes) == ["a", "b", "c", "d"]
    b = outcomes["b"]
    assert (b.status, b.attempts, b.result) == ("retried", 2, 20)
    assert b.error == "worker killed by SIGKILL"
    for key, value in (("a", 10), ("c", 30), ("d", 40)):
        assert (outcomes[key].status, outcomes[key].attempts) == ("ok", 1)
        assert outcomes[key].result == value and outcomes[key].error is None


def test_a_worker_killed_on_every_attempt_fails_its_job_only() -> None:
    outcomes = run_isolated(_job, [("die", 1), ("ok", 2)], ["dies", "lives"], workers=1)
    dies = outcomes["dies"]
    assert (dies.status, dies.attempts, dies.result) == ("failed", 2, None)
    assert "SIGKILL" in (dies.error or "")
    assert (outcomes["lives"].status, outcomes["lives"].result) == ("ok", 20)


def test_a_python_exception_is_raised_not_retried() -> None:
    with pytest.raises(ValueError, match="job 2 is buggy"):
        run_isolated(_job, [("ok", 1), ("raise", 2)], ["a", "b"], workers=2)


def test_run_isolated_needs_distinct_keys() -> None:
    with pytest.raises(ValueError, match="distinct key"):
        run_isolated(_job, [("ok", 1), ("ok", 2)], ["a", "a"], workers=1)


def test_fault_injection_config() -> None:
    from semdrive.driving.stage import FaultInjection

    off = FaultInjection.from_config({"chapter": None, "step": None, "attempts": [1]})
    assert off.hook("helsinki_00:1", 1) is None
    on = FaultInjection.from_config({"chapter": "helsinki_00:1", "step": 5, "attempts": [1]})
    assert on.hook("helsinki_00:1", 2) is None and on.hook("countryside_00:1", 1) is None
    assert on.hook("helsinki_00:1", 1) is not None
    with pytest.raises(ValueError, match=r"fault_injection: unknown key .chapters."):
        FaultInjection.from_config({"chapters": "helsinki_00:1"})


# ---- the drive stage, a worker killed mid-chapter -------------------------------------------

#: Both chapters 1 of the tiny world as test chapters, each cut to 8 s (fast, and the cut
#: itself is checked); the human replay in two workers.
CUT_S = 8.0


def _drive(tiny_world: Path, out_root: Path, attempts: str) -> dict:
    from semdrive.config import load_config
    from semdrive.driving.stage import drive_stage

    overrides = [
        "world=tiny", f"paths.data_dir={tiny_world}", "driver=human", f"drive.out_root={out_root}",
        "world.pipeline.splits.test=[countryside_00:1,helsinki_00:1]",
        "world.pipeline.splits.val=[]", "drive.workers=2", "drive.plots=false",
        f"drive.max_chapter_s={CUT_S}", "drive.fault_injection.chapter=helsinki_00:1",
        "drive.fault_injection.step=30", f"drive.fault_injection.attempts={attempts}",
    ]  # fmt: skip
    metrics = drive_stage(load_config("drive", overrides, resolve=False))
    written = json.loads((out_root / "human" / "metrics.json").read_text())
    assert written["outcomes"] == metrics["outcomes"]
    return written


def test_the_stage_survives_a_killed_drive_worker(tiny_world: Path, tmp_path: Path) -> None:
    import pandas as pd

    retried = _drive(tiny_world, tmp_path / "retried", "[1]")
    assert retried["outcomes"]["helsinki_00:1"] == {
        "status": "retried", "attempts": 2, "error": "worker killed by SIGKILL",
    }  # fmt: skip
    assert retried["outcomes"]["countryside_00:1"]["status"] == "ok"
    assert (retried["chapters_retried"], retried["chapters_failed"]) == (1, 0)
    assert retried["chapters"]["helsinki_00:1"]["status"] == "retried"
    assert retried["max_chapter_s"] == CUT_S
    steps = pd.read_parquet(tmp_path / "retried" / "human" / "steps.parquet")
    assert set(steps.route) == {"countryside_00", "helsinki_00"}
    # the cut: the replay ends with the human's log at 8 s, its route completed
    assert steps.time_s.max() < CUT_S
    assert retried["total"]["route_completion_pct"] == 100.0

    failed = _drive(tiny_world, tmp_path / "failed", "[1,2]")
    assert failed["outcomes"]["helsinki_00:1"]["status"] == "failed"
    assert failed["outcomes"]["helsinki_00:1"]["attempts"] == 2
    assert (failed["chapters_retried"], failed["chapters_failed"]) == (0, 1)
    assert failed["failed_chapters"] == ["helsinki_00:1"]
    assert list(failed["chapters"]) == ["countryside_00:1"]  # scored without the lost one
    steps = pd.read_parquet(tmp_path / "failed" / "human" / "steps.parquet")
    assert set(steps.route) == {"countryside_00"}
    # the chapter that lived drove the same in both stages
    lived = failed["chapters"]["countryside_00:1"]
    assert lived == retried["chapters"]["countryside_00:1"]
