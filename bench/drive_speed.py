"""Speed of closed-loop driving: simulated seconds per wall second, one core per drive.

Each driver (the replayed human, SUMO's own driver and the given trained models) drives one
test chapter of a world ``--runs`` times, in this process, one torch thread, without plots or
video; it prints per driver the median real-time factor of the drive itself (10 Hz steps:
``1.0`` = 10 steps per wall second: real time) and the median set-up
time (the world run to the chapter's start, the model and the route's features)::

    python bench/drive_speed.py --world tiny --experiments camera full
    python bench/drive_speed.py --world embedded --chapter helsinki_03:0 --experiments camera

The models need their checkpoints (``checkpoint_dir`` of ``conf/train.yaml``, seed 0).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from semdrive.config import load_config
from semdrive.driving.stage import drive_stage


def drive_once(world: str, driver: list[str], chapter: str | None, out_root: Path) -> dict:
    """One drive of one chapter; its harness timings."""
    overrides = [
        *driver, f"world={world}", "drive.workers=1", "drive.plots=false",
        "drive.video_frames=0", f"drive.out_root={out_root}",
    ]  # fmt: skip
    if chapter:
        overrides.append(f"drive.chapters=[{chapter}]")
    metrics = drive_stage(load_config("drive", overrides, resolve=False))
    (key, seconds), *_ = metrics["seconds"].items()
    return {"chapter": key, **seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--world", default="tiny")
    parser.add_argument("--chapter", default=None, help="route:chapter (default: the first)")
    parser.add_argument("--experiments", nargs="*", default=["camera"])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    drivers = {"human": ["driver=human"], "sumo": ["driver=sumo"]}
    drivers.update({e: [f"+experiment={e}", "seed=0"] for e in args.experiments})
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, driver in drivers.items():
            runs = [
                drive_once(args.world, driver, args.chapter, Path(tmp)) for _ in range(args.runs)
            ]
            factor = statistics.median(r["simulated_s"] / r["drive_s"] for r in runs)
            results[name] = {
                "chapter": runs[0]["chapter"],
                "simulated_s": runs[0]["simulated_s"],
                "real_time_factor": round(factor, 2),
                "setup_s": round(statistics.median(r["setup_s"] for r in runs), 1),
            }
            print(json.dumps({name: results[name]}), flush=True)


if __name__ == "__main__":
    main()
