"""Shard throughput: reading samples from WebDataset shards vs. the raw Drive360 layout,
and what a render + semantic-map model reads from the shards vs. the sample index
(``semdrive samples``).

Reads the same number of training samples (decoded to tensors by the same
``SampleDecoder``) once from the ``shards`` stage's tar files and once from
the JPEG/PNG folders + CSV through the same ``SampleAssembler``, side by side
in one run, and times writing shards (samples/s). Medians of ``--repeats``.

    python bench/shards_speed.py --data data/embedded --samples 2000
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from semdrive.config import load_config, to_dict
from semdrive.dataset.datamodule import RawSamples, SampleDecoder, ShardDataModule
from semdrive.dataset.samples import SampleAssembler, SampleSpec, sample_index
from semdrive.dataset.shards import SplitSpec, write_shards
from semdrive.recording.reader import list_routes, read_embedded_route
from semdrive.recording.schema import ANNOTATED_FILE


def _tables(data: Path) -> list:
    recordings = data / "recordings"
    return [
        read_embedded_route(
            data / "annotated" / r.name,
            csv_name=ANNOTATED_FILE,
            images_root=recordings,
            image_check="none",
        )[0]
        for r in list_routes(recordings)
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", default="data/embedded")
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--write-samples", type=int, default=3000)
    args = parser.parse_args(argv)
    # One thread, as in a DataLoader worker: intra-op threads on tiny tensors only contend.
    torch.set_num_threads(1)
    data = Path(args.data)
    cfg = to_dict(load_config("shards", [f"paths.data_dir={data}"]))
    spec = SampleSpec(int(cfg["history"]), int(cfg["stride"]), tuple(cfg["renders"]))
    module = ShardDataModule(str(data / "shards"), batch_size=1, renders=spec.renders)

    def from_shards() -> float:
        loader = module._loader("train", train=True)
        started = time.perf_counter()
        count = sum(len(b["meta"]) for b in itertools.islice(loader, args.samples))
        return count / (time.perf_counter() - started)

    tables = _tables(data)
    table = tables[0].sort_values(["chapter", "frame"]).reset_index(drop=True)
    subsets = cfg["subsets"]
    assembler = SampleAssembler(table, spec, data / "recordings", data / "annotated", subsets)
    positions = sample_index(table, spec)
    order = np.random.default_rng(0).permutation(positions)[: args.samples]
    raw = RawSamples(assembler, order, SampleDecoder(module.normalisation, spec.history))

    def from_raw() -> float:
        started = time.perf_counter()
        for i in range(len(raw)):
            raw[i]
        return len(raw) / (time.perf_counter() - started)

    def write() -> float:
        part = tables[0].iloc[: args.write_samples + 100]
        out = Path(tempfile.mkdtemp(prefix="shards-bench-"))
        try:
            started = time.perf_counter()
            stats = write_shards(
                [part],
                out / "s",
                recordings_root=data / "recordings",
                renders_root=data / "annotated",
                spec=spec,
                splits=SplitSpec(),
                subsets=cfg["subsets"],
            )
            return stats["samples"]["train"] / (time.perf_counter() - started)
        finally:
            shutil.rmtree(out)

    def model_inputs(samples_dir: Path | None) -> float:
        """Training batches of 32 with the inputs of a render + semantic-map model."""
        dm = ShardDataModule(
            str(data / "shards"), batch_size=32, render_size=(64, 64), camera=False,
            samples_dir=samples_dir, train_every_n_frames=2,
        )  # fmt: skip
        dm.select_inputs(["here", "features"])
        loader = dm._loader("train", train=True, every_n_frames=2)
        batches = max(1, args.samples // 32)
        started = time.perf_counter()
        count = sum(len(b["meta"]) for b in itertools.islice(loader, batches))
        return count / (time.perf_counter() - started)

    index_dir = data / "samples"
    results: dict[str, list[float]] = {
        "shards": [], "raw": [], "write": [], "inputs_shards": [], "inputs_index": []
    }  # fmt: skip
    for _ in range(args.repeats):
        if index_dir.is_dir():
            results["inputs_shards"].append(model_inputs(None))
            results["inputs_index"].append(model_inputs(index_dir))
        results["shards"].append(from_shards())
        results["raw"].append(from_raw())
        results["write"].append(write())
    median = {k: round(statistics.median(v), 1) for k, v in results.items() if v}
    print(
        json.dumps(
            {
                "data": str(data),
                "history": spec.history,
                "renders": list(spec.renders),
                "samples_read": args.samples,
                "read_samples_per_s_shards": median["shards"],
                "read_samples_per_s_raw_layout": median["raw"],
                "shards_over_raw": round(median["shards"] / median["raw"], 2),
                "write_samples_per_s": median["write"],
                "model_inputs_samples_per_s_shards": median.get("inputs_shards"),
                "model_inputs_samples_per_s_index": median.get("inputs_index"),
                "torch_threads": torch.get_num_threads(),
                "load_average": os.getloadavg()[0],
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
