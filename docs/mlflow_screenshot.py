"""docs/mlflow.png: the MLflow UI comparing the evaluated runs, taken with headless Chromium.

    python docs/mlflow_screenshot.py [--db mlflow.db] [--world embedded] [--size embedded]

Starts ``mlflow ui`` on the sqlite store, opens MLflow's compare-runs page for the newest
evaluated run of every experiment (the runs the report uses) and saves a screenshot.
Needs the Debian package ``chromium``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

from mlflow.tracking import MlflowClient

from semdrive.evaluation.report import latest_runs

EXPERIMENTS = ["xu2017", "hecker2018", "camera", "render", "maps_only", "semantic", "segmask",
               "attention", "humanlike", "full"]  # fmt: skip


def wait_for(url: str, seconds: float = 120.0) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(1.0)
    raise TimeoutError(f"{url} did not answer within {seconds} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="mlflow.db")
    parser.add_argument("--world", default="embedded")
    parser.add_argument("--size", default="embedded")
    parser.add_argument("--out", default="docs/mlflow.png")
    parser.add_argument("--port", type=int, default=5055)
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium not found: apt-get install chromium")
    uri = f"sqlite:///{Path(args.db).resolve()}"
    runs = latest_runs(uri, "semdrive", EXPERIMENTS, args.world, args.size)
    ids = [run.info.run_id for run in runs.values() if run is not None]
    if not ids:
        raise SystemExit(f"no evaluated runs in {args.db} for the {args.world} world")
    experiment = MlflowClient(uri).get_experiment_by_name("semdrive").experiment_id
    base = f"http://127.0.0.1:{args.port}"
    query = urllib.parse.urlencode(
        {"runs": json.dumps(ids), "experiments": json.dumps([experiment])}
    )
    server = subprocess.Popen(
        ["mlflow", "ui", "--backend-store-uri", uri, "--host", "127.0.0.1",
         "--port", str(args.port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        wait_for(base + "/")
        subprocess.run(
            [chromium, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             "--window-size=1800,2600", "--virtual-time-budget=30000",
             f"--screenshot={Path(args.out).resolve()}", f"{base}/#/compare-runs?{query}"],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300,
        )  # fmt: skip
    finally:
        server.terminate()
        server.wait(timeout=30)
    print(f"wrote {args.out}: {len(ids)} runs compared")


if __name__ == "__main__":
    main()
