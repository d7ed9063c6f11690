"""Chapters driven in worker processes that may die: a crash costs its chapter, not the stage.

libsumo runs in the worker's own process, so a segmentation fault in SUMO (or the OOM killer,
or a ``kill -9``) ends the worker without a Python exception. ``multiprocessing.Pool``
replaces such a worker silently and waits for its task for ever; here a
:class:`concurrent.futures.ProcessPoolExecutor` (spawn) notices at once (``BrokenProcessPool``)
and :func:`run_isolated` goes on:

- **Who is charged.** A broken executor fails every future it still holds, not only the dead
  worker's. Each attempt writes a marker (its pid) when it starts; once the executor has shut
  down, a chapter counts as *lost* where its worker died of itself (any exit but the SIGTERM
  the executor sends the surviving workers). Lost chapters are charged an attempt; the other
  chapters in flight (the survivors' chapters, killed by the executor, and the queued ones)
  are re-queued uncharged. Where nothing can be told apart (no marker, no exit code), every
  chapter that had started is charged, so each break charges at least one chapter and the
  loop ends.
- **One retry.** A lost chapter is retried once, in a fresh executor (fresh processes); lost
  again, it is recorded as ``failed``. Outcomes: ``ok``, ``retried`` (lost once, then done),
  ``failed``.
- **Bugs stay loud.** An exception raised by the job's Python code is re-raised here (the
  executor is shut down, queued jobs cancelled): only a dead process is retried.

Worker processes persist across jobs within an executor, so a job function may keep what it
loaded (networks, maps) in module globals for the worker's next chapters.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import signal
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Generic, TypeVar

log = logging.getLogger(__name__)

J = TypeVar("J")
R = TypeVar("R")

#: How often a chapter whose worker died is started at most.
MAX_ATTEMPTS = 2


@dataclass(frozen=True)
class Outcome(Generic[R]):
    """What became of one job: ``ok`` (first attempt), ``retried`` (its worker died once, the
    retry finished) or ``failed`` (its worker died on every attempt; ``result`` is None)."""

    key: str
    status: str
    attempts: int
    result: R | None = None
    error: str | None = None  # why the last lost attempt was lost


def _marker(folder: Path, key: str, attempt: int) -> Path:
    return folder / f"{re.sub(r'[^A-Za-z0-9_.-]', '_', key)}.{attempt}.pid"


def _attempt(fn: Callable[[J, int], R], job: J, key: str, attempt: int, folder: str) -> R:
    """In the worker: mark the start (pid), then run the job."""
    _marker(Path(folder), key, attempt).write_text(str(os.getpid()))
    return fn(job, attempt)


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "worker died (exit status unknown)"
    if code < 0:
        try:
            return f"worker killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"worker killed by signal {-code}"
    return f"worker exited with status {code}"


def _lost_in_flight(
    in_flight: dict[str, int], folder: Path, exit_codes: dict[int, int | None]
) -> dict[str, str]:
    """Which of the chapters in flight when the executor broke lost their worker (see the
    module docstring): {key: reason}."""
    started: dict[str, int | None] = {}
    for key, attempt in in_flight.items():
        marker = _marker(folder, key, attempt)
        if marker.is_file():
            text = marker.read_text().strip()
            started[key] = int(text) if text.isdigit() else None
    lost = {}
    for key, pid in started.items():
        if pid is None or pid not in exit_codes:
            continue
        code = exit_codes[pid]
        if code is not None and code != -signal.SIGTERM:
            lost[key] = _exit_reason(code)
    if not lost:  # cannot tell: every chapter that had started is charged
        lost = {key: "worker died (which one could not be told)" for key in started}
    if not lost:  # nothing had started (a worker died at start-up): all are charged
        lost = dict.fromkeys(in_flight, "worker died before its chapter started")
    return lost


def run_isolated(
    fn: Callable[[J, int], R],
    jobs: Sequence[J],
    keys: Sequence[str],
    workers: int,
    *,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> dict[str, Outcome[R]]:
    """Run ``fn(job, attempt)`` for every job (``attempt`` = 1, or 2 for the retry) in up to
    ``workers`` spawned processes; return each job's :class:`Outcome` by key. ``fn`` must be
    importable (a module-level function); ``initializer(*initargs)`` runs once per worker."""
    if len(set(keys)) != len(keys) or len(keys) != len(jobs):
        raise ValueError("run_isolated needs one distinct key per job")
    if workers < 1:
        raise ValueError("run_isolated needs at least one worker")
    job_of = dict(zip(keys, jobs, strict=True))
    attempts = dict.fromkeys(keys, 0)  # attempts charged so far
    errors: dict[str, str] = {}
    outcomes: dict[str, Outcome[R]] = {}
    queue = list(keys)
    folder = Path(tempfile.mkdtemp(prefix="semdrive-pool-"))
    try:
        while queue:
            futures, processes = _run_round(fn, job_of, queue, attempts, workers, folder,
                                             initializer, initargs)  # fmt: skip
            in_flight: dict[str, int] = {}
            for future, key in futures.items():
                error = future.exception()
                if error is None:
                    status = "retried" if attempts[key] else "ok"
                    outcomes[key] = Outcome(
                        key, status, attempts[key] + 1, future.result(), errors.get(key)
                    )
                elif isinstance(error, BrokenProcessPool):
                    in_flight[key] = attempts[key] + 1
                else:  # cannot happen: _run_round re-raises the job's own exceptions
                    raise error
            codes = {pid: p.exitcode for pid, p in processes.items()}
            lost = _lost_in_flight(in_flight, folder, codes) if in_flight else {}
            queue = []
            for key in in_flight:
                if key in lost:
                    attempts[key] += 1
                    errors[key] = lost[key]
                    if attempts[key] >= MAX_ATTEMPTS:
                        log.error("chapter %s failed: %s, on each of %d attempts", key,
                                  lost[key], attempts[key])  # fmt: skip
                        outcomes[key] = Outcome(key, "failed", attempts[key], None, lost[key])
                        continue
                    log.warning("chapter %s lost (%s): retried in a fresh process", key, lost[key])
                queue.append(key)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {key: outcomes[key] for key in keys}


def _run_round(
    fn: Callable[[J, int], R],
    job_of: dict[str, J],
    queue: list[str],
    attempts: dict[str, int],
    workers: int,
    folder: Path,
    initializer: Callable[..., None] | None,
    initargs: tuple[Any, ...],
) -> tuple[dict[Future, str], dict[int, Any]]:
    """One executor over the queued jobs until all are done or it breaks; returns the futures
    (all done) and the executor's processes by pid (their exit codes, after the shutdown).
    A job's own exception is re-raised, the queued jobs cancelled."""
    executor = ProcessPoolExecutor(
        min(workers, len(queue)), mp_context=get_context("spawn"), initializer=initializer,
        initargs=initargs,
    )  # fmt: skip
    futures: dict[Future, str] = {}
    try:
        for key in queue:
            args = (fn, job_of[key], key, attempts[key] + 1, str(folder))
            futures[executor.submit(_attempt, *args)] = key
        # the workers are spawned on submit; their exit codes tell who died of itself
        processes = dict(getattr(executor, "_processes", None) or {})
        pending: set[Future] = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_EXCEPTION)
            errors = [f.exception() for f in done]
            for error in errors:
                if error is not None and not isinstance(error, BrokenProcessPool):
                    raise error
            if any(isinstance(e, BrokenProcessPool) for e in errors):
                break  # the executor fails the rest of its futures at once
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
    return futures, processes


def crash_here() -> None:
    """End this process at once, as a segmentation fault in libsumo would (SIGKILL: no
    handler, no clean-up, no core file); the fault-injection hook's action."""
    with contextlib.suppress(Exception):
        logging.shutdown()
    os.kill(os.getpid(), signal.SIGKILL)
