"""The ``samples`` stage: the shards' samples as plain arrays, for random access on a CPU.

A WebDataset shard is read member by member: a tar header per file, 15 files per sample
here, which on a 2-core machine caps the loader at about a hundred samples per second and
makes one validation pass (which reads the whole split to keep one frame in ten) cost
minutes. The index holds the same samples (the same split, sample rules and training
selection: :func:`semdrive.dataset.shards.plan_samples`) as arrays, for the frames that
training and evaluation read (``every_n_frames`` per split), with everything a model needs
besides the camera: the semantic map vectors, the targets, the meta dicts and the route
renders of step t (the only step the visual map reads) at the training size. Together with
the perception cache for the camera, a sample is a few array lookups. A model that reads
the pixels (``model/camera=resnet18_lstm``) or another frame step still reads the shards.

Layout under ``out_dir``::

    <split>/features.npy   (N, K, F) float32    <split>/target.npy  (N, 3, 2) float32
    <split>/<render>.npy   (N, 3, S, S) uint8   <split>/meta.jsonl  one JSON dict per sample
    index.json             counts, frame steps, render size, the sample spec
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from semdrive.dataset.samples import SampleSpec
from semdrive.io import atomic_dir, write_json
from semdrive.layout import DataLayout

log = logging.getLogger(__name__)
INDEX_FILE = "index.json"
SPLITS = ("train", "val", "test")


def decode_image(data: bytes, size: tuple[int, int] | None) -> np.ndarray:
    """Encoded image bytes -> RGB uint8 (H, W, 3), resized (INTER_AREA) to ``size`` = (W, H)."""
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if array is None:
        raise ValueError("undecodable image in sample")
    array = cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
    if size is not None and (array.shape[1], array.shape[0]) != tuple(size):
        array = cv2.resize(array, tuple(size), interpolation=cv2.INTER_AREA)
    return array


def write_index(
    plan: Any,
    out_dir: Path | str,
    *,
    spec: SampleSpec,
    every_n_frames: Mapping[str, int],
    render_size: int,
) -> dict[str, Any]:
    """Write the planned samples (a :class:`~semdrive.dataset.shards.SamplePlan`) whose frame
    number is a multiple of their split's ``every_n_frames``."""
    started = time.perf_counter()
    counts: dict[str, int] = {}
    size = (int(render_size), int(render_size))
    # renders every route has (a Drive360 copy may lack one): only those are stored
    assemblers = [a for items in plan.per_split.values() for a, _ in items]
    renders = [
        r for r in spec.renders
        if all(a.renders_root is not None and r in a.table for a in assemblers)
    ]  # fmt: skip
    with atomic_dir(out_dir) as tmp:
        for split in SPLITS:
            step = int(every_n_frames[split])
            items = [
                (a, t) for a, t in plan.per_split[split] if int(a.table["frame"].iat[t]) % step == 0
            ]
            folder = tmp / split
            folder.mkdir()
            rows = [(a, t, a.history_rows(t)) for a, t in items]
            np.save(
                folder / "features.npy", _stack([a.features[r] for a, _, r in rows], np.float32)
            )
            np.save(folder / "target.npy", _stack([a.target(t) for a, t, _ in rows], np.float32))
            for render in renders:
                images = []
                for a, t, _ in rows:
                    path = a.renders_root / a.table[render].iat[t]
                    images.append(decode_image(path.read_bytes(), size).transpose(2, 0, 1))
                np.save(folder / f"{render}.npy", _stack(images, np.uint8))
            with (folder / "meta.jsonl").open("w") as f:
                for a, t, _ in rows:
                    f.write(json.dumps(a.meta(t), sort_keys=True) + "\n")
            counts[split] = len(items)
        info = {
            "samples": counts,
            "every_n_frames": {s: int(every_n_frames[s]) for s in SPLITS},
            "render_size": int(render_size),
            "renders": renders,
            "spec": {"history": spec.history, "stride": spec.stride},
            "write_s": round(time.perf_counter() - started, 1),
        }
        write_json(info, tmp / INDEX_FILE)
    log.info("sample index: %s", counts)
    return info


def _stack(arrays: list[np.ndarray], dtype: type) -> np.ndarray:
    return np.stack(arrays).astype(dtype) if arrays else np.zeros((0,), dtype)


class SampleIndex:
    """One split of the index, memory-mapped."""

    def __init__(self, folder: Path | str, split: str) -> None:
        root = Path(folder)
        info_path = root / INDEX_FILE
        if not info_path.is_file():
            raise FileNotFoundError(f"{info_path} not found: run `semdrive samples` first")
        self.info = json.loads(info_path.read_text())
        self.split = split
        self.folder = root / split
        self.features = np.load(self.folder / "features.npy", mmap_mode="r")
        self.target = np.load(self.folder / "target.npy", mmap_mode="r")
        with (self.folder / "meta.jsonl").open() as f:
            self.meta = [json.loads(line) for line in f]
        self._renders: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.meta)

    def render(self, name: str) -> np.ndarray:
        if name not in self._renders:
            self._renders[name] = np.load(self.folder / f"{name}.npy", mmap_mode="r")
        return self._renders[name]

    @classmethod
    def usable(
        cls,
        folder: Path | str | None,
        split: str,
        every_n_frames: int,
        render_size: int | None,
        renders: tuple[str, ...] = (),
    ) -> bool:
        """Whether the index at ``folder`` serves this split at this frame step, render size
        and renders (its step must divide the requested one)."""
        if folder is None or not (Path(folder) / INDEX_FILE).is_file():
            return False
        info = json.loads((Path(folder) / INDEX_FILE).read_text())
        step_ok = every_n_frames % int(info["every_n_frames"][split]) == 0
        size_ok = render_size is None or int(info["render_size"]) == int(render_size)
        return step_ok and size_ok and set(renders) <= set(info["renders"])


def samples_stage(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The DVC stage: plan the samples exactly as the shards stage does, write the index."""
    from semdrive.dataset.shards import plan_from_config

    plan, spec = plan_from_config(cfg)
    index = cfg["index"]
    return write_index(
        plan,
        DataLayout(cfg["paths"]["data_dir"]).samples,
        spec=spec,
        every_n_frames=dict(index["every_n_frames"]),
        render_size=int(index["render_size"]),
    )
