"""Training speed of every experiment: sequences/s of a full training step.

One step is what the Lightning Trainer runs per batch: forward, loss, backward and the
Adam step (for the human-like models also the discriminator's update). The batch is a
fixed random batch in the batch contract at the chosen size (image size, K and render
size from ``conf/size/<size>.yaml``); it prints the median over ``--steps`` timed steps
after ``--warmup`` untimed ones (the best of ``--repeats`` such medians), on the CPU with
``--threads`` threads and, when there is one, on the GPU::

    python bench/train_speed.py
    python bench/train_speed.py --size paper --device cuda --steps 20
    python bench/train_speed.py --experiments camera attention --threads 1 --repeats 3

The load average is printed too: on a shared machine other processes slow the CPU
figures down, badly so with two OpenMP threads.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time
import warnings

import torch
from lightning.pytorch import Callback, LightningModule, Trainer, seed_everything
from torch.utils.data import DataLoader

from semdrive.experiment import available_experiments, build_lightning_module, compose_experiment
from semdrive.models.batch import random_batch


class StepTimer(Callback):
    """Wall time of each training step, synchronising the GPU at both ends."""

    def __init__(self) -> None:
        self.seconds: list[float] = []
        self._start = 0.0

    @staticmethod
    def _sync(module: LightningModule) -> None:
        if module.device.type == "cuda":
            torch.cuda.synchronize(module.device)

    def on_train_batch_start(self, trainer, module, batch, batch_idx) -> None:
        self._sync(module)
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:
        self._sync(module)
        self.seconds.append(time.perf_counter() - self._start)


def seconds_per_step(
    name: str, size: str, device: str, batch_size: int, warmup: int, steps: int, repeats: int
) -> tuple[float, float, int]:
    """(s/step, trainable parameters in millions, K) of one experiment on one device.

    s/step is the median of ``steps`` timed steps, the smallest such median of ``repeats``
    consecutive groups (timeit's best-of: other processes only ever make a step slower).
    """
    seed_everything(0, verbose=False)
    cfg = compose_experiment(name, size=size)
    module = build_lightning_module(cfg)
    s = cfg.size
    batch = random_batch(
        batch_size,
        s.history,
        (s.image_height, s.image_width),
        (s.map_size, s.map_size),
        cfg.model.net.feature_dim,
    )
    timer = StepTimer()
    trainer = Trainer(
        accelerator=device,
        devices=1,
        max_steps=warmup + steps * repeats,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        callbacks=[timer],
    )
    trainer.fit(module, DataLoader([batch] * (warmup + steps * repeats), batch_size=None))
    timed = timer.seconds[warmup:]
    best = min(statistics.median(timed[i : i + steps]) for i in range(0, len(timed), steps))
    parameters = sum(p.numel() for p in module.parameters() if p.requires_grad) / 1e6
    return best, parameters, s.history


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", default="embedded", help="conf/size/<size>.yaml")
    parser.add_argument("--experiments", nargs="*", default=None, help="default: all")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=1, help="best of this many medians")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    warnings.filterwarnings("ignore", ".*validation_step.*val_dataloader.*")
    warnings.filterwarnings("ignore", ".*module\\(s\\) in eval mode.*")  # the frozen segmentation
    warnings.filterwarnings("ignore", ".*LeafSpec.*")
    for noisy in ("lightning.pytorch", "lightning.fabric", "semdrive.perception.segmentation"):
        logging.getLogger(noisy).setLevel(logging.ERROR)
    if args.device == "auto":
        devices = ["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"]
    else:
        devices = [args.device]
    names = args.experiments or available_experiments()

    print(
        f"torch {torch.__version__}, {args.threads} CPU threads, size={args.size}, batch "
        f"{args.batch_size}, median of {args.steps} steps after {args.warmup} warm-up, "
        f"best of {args.repeats}"
    )
    for device in devices:
        label = torch.cuda.get_device_name() if device == "cuda" else f"cpu x{args.threads}"
        print(f"\n{label}; load average {os.getloadavg()[0]:.1f}")
        print(f"{'experiment':<12} {'K':>3} {'params M':>9} {'s/step':>8} {'seq/s':>8}")
        for name in names:
            seconds, params, history = seconds_per_step(
                name, args.size, device, args.batch_size, args.warmup, args.steps, args.repeats
            )
            print(
                f"{name:<12} {history:>3} {params:>9.2f} {seconds:>8.3f} "
                f"{args.batch_size / seconds:>8.1f}",
                flush=True,
            )
        print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
