"""Does a killed run resumed from ``last.ckpt`` end with the weights of an uninterrupted run?

Trains one experiment for two epochs in one go, and once as one epoch followed by a
second call with ``ckpt_path=last`` (what a user does after a kill), same seed, then
prints the largest absolute and the relative L2 difference of the final weights.

    python bench/resume_check.py --data /tmp/simtiny --experiment camera
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from semdrive.config import conf_dir


def _cfg(data: Path, out: Path, experiment: str, *overrides: str):
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(
            "train",
            [
                f"+experiment={experiment}",
                "world=tiny",
                f"paths.data_dir={data}",
                "data.num_workers=0",
                f"logger.tracking_uri=sqlite:///{out / 'mlflow.db'}",
                f"checkpoint_dir={out}",
                "trainer.limit_val_batches=1",
                *overrides,
            ],
        )


def _weights(folder: Path) -> dict[str, torch.Tensor]:
    state = torch.load(folder / "last.ckpt", map_location="cpu", weights_only=False)
    return {k: v.float() for k, v in state["state_dict"].items() if v.is_floating_point()}


def main() -> int:
    from semdrive.training.run import train

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", required=True)
    parser.add_argument("--experiment", default="camera")
    args = parser.parse_args()
    data = Path(args.data)
    with tempfile.TemporaryDirectory() as tmp:
        one, two = Path(tmp) / "straight", Path(tmp) / "resumed"
        train(_cfg(data, one, args.experiment, "trainer.max_epochs=2"))
        train(_cfg(data, two, args.experiment, "trainer.max_epochs=1"))
        train(_cfg(data, two, args.experiment, "trainer.max_epochs=2", "ckpt_path=last"))
        a, b = _weights(one), _weights(two)
        max_abs = max(float((a[k] - b[k]).abs().max()) for k in a)
        num = sum(float((a[k] - b[k]).pow(2).sum()) for k in a) ** 0.5
        den = sum(float(a[k].pow(2).sum()) for k in a) ** 0.5
        print(json.dumps({"experiment": args.experiment, "max_abs_diff": max_abs,
                          "relative_l2_diff": num / den}, indent=2))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
