"""Per-stage wall times of one ``dvc repro``, from its log with a Unix time on every line.

Record the main job with every line stamped, then table it::

    dvc repro 2>&1 | python bench/stage_times.py --stamp > logs/repro.log
    python bench/stage_times.py logs/repro.log            # a markdown table, stage groups

A stage's time runs from its ``Running stage '<name>'`` line to the next stage's (or the
log's last line); a matrix or foreach stage (``fit@camera``, ``drive@full``) is summed into
its group, with the count and the range of its members.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

RUNNING = re.compile(r"Running stage '([^']+)'")


def stamp() -> None:
    """Copy stdin to stdout with ``<unix time> `` before each line, flushed as it comes."""
    for line in sys.stdin:
        sys.stdout.write(f"{time.time():.1f} {line}")
        sys.stdout.flush()


def stage_seconds(lines: list[str]) -> dict[str, float]:
    """Wall seconds of every stage that ran, in the order they ran."""
    starts: list[tuple[str, float]] = []
    last = None
    for line in lines:
        head, _, rest = line.partition(" ")
        try:
            t = float(head)
        except ValueError:
            continue  # a line without a stamp
        last = t
        match = RUNNING.search(rest)
        if match:
            starts.append((match.group(1), t))
    if last is None:
        return {}
    ends = [t for _, t in starts[1:]] + [last]
    return {name: end - t for (name, t), end in zip(starts, ends, strict=True)}


def table(seconds: dict[str, float]) -> str:
    groups: dict[str, list[float]] = defaultdict(list)
    for name, s in seconds.items():
        groups[name.split("@")[0]].append(s)
    rows = ["| stage | runs | wall s | per run s |", "|---|---:|---:|---|"]
    for name, values in groups.items():
        spread = f"{min(values):.0f}-{max(values):.0f}" if len(values) > 1 else ""
        rows.append(f"| {name} | {len(values)} | {sum(values):.0f} | {spread} |")
    rows.append(f"| **total** | {len(seconds)} | {sum(seconds.values()):.0f} | |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path, help="a stamped dvc repro log")
    parser.add_argument("--stamp", action="store_true", help="stamp stdin's lines instead")
    parser.add_argument("--per-stage", action="store_true", help="every stage, not groups")
    args = parser.parse_args()
    if args.stamp:
        stamp()
        return
    if args.log is None:
        parser.error("give a log, or --stamp")
    seconds = stage_seconds(args.log.read_text().splitlines())
    if args.per_stage:
        print("\n".join(f"{name}\t{s:.0f}" for name, s in seconds.items()))
    else:
        print(table(seconds))


if __name__ == "__main__":
    main()
