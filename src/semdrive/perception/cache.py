"""The ``perception`` stage: what is frozen, computed once per camera frame.

A driving model reads K frames per sample, and a training run sees each frame thousands of
times; running a frozen network on it every time costs most of a CPU step. This stage runs
the frozen perception once per recorded frame and writes, per route, what the models read:

* ``features``: the segmentation network's backbone output (MobileNetV3-Large's last stage,
  960 channels at 1/16 of the frame), average-pooled to ``feature_grid`` cells, float16.
  The backbone was trained on the world's label images of the *training* routes only (the
  ``segmentation`` stage), so it is the camera encoder this project can make offline: the
  paper starts its camera ResNet from pretrained weights too.
* ``masks``: the 19 softmax confidence masks at ``mask_size``, uint8 (confidence x 255):
  the input of the segmentation-mask and attention models.
* ``label_masks`` (the oracle; only where the recordings have label images, as the embedded
  world's do): each class's share of the ground-truth label pixels of a mask cell, uint8
  (share x 255), the masks a perfect segmentation would give at ``mask_size``: the upper
  bound of what the mask models can read (``data.masks_from=labels``).
* ``flow``: dense optical flow from the previous frame (OpenCV's DIS, 0.1 s at 10 Hz) at
  ``mask_size``, in frame widths per second, float16; zeros on a chapter's first frame. A
  frozen network pooled per frame hides motion, which the paper's end-to-end ResNet learns
  from the K frames; the flow gives a cached model that cue.

Layout under ``out_dir``::

    <route>/frames.npy    (N, 2) int64: chapter, frame number of each row
    <route>/features.npy  (N, C, gh, gw) float16
    <route>/masks.npy     (N, 19, mh, mw) uint8
    <route>/label_masks.npy (N, 19, mh, mw) uint8, where the recordings have labels
    <route>/flow.npy      (N, 2, mh, mw) float16
    perception.json       shapes, the network, timings, skipped frames

The whole folder appears atomically. :class:`PerceptionCache` reads it (memory-mapped).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from torch import Tensor

from semdrive.contracts import PERCEPTION_FILE
from semdrive.io import atomic_dir, write_json
from semdrive.perception.segmentation import FrozenSegmentation, load_segmentation
from semdrive.recording.reader import read_recordings
from semdrive.recording.schema import CAMERA_FRONT, CAMERA_FRONT_LABEL

log = logging.getLogger(__name__)
CACHE_FILE = PERCEPTION_FILE  # semdrive.contracts: the one name of the file
ARRAYS = ("features", "masks", "flow")  # every cache has these
ORACLE_ARRAY = "label_masks"  # where the recordings have label images


@dataclass(frozen=True)
class CacheSpec:
    """What the cache holds per frame; (width, height) sizes like OpenCV's."""

    image_size: tuple[int, int] = (160, 90)  # the frames the network reads
    feature_grid: tuple[int, int] = (4, 2)  # backbone cells kept (pooled)
    mask_size: tuple[int, int] = (32, 18)  # confidence masks and flow
    frame_step: int = 1  # cache frames whose number is a multiple of this
    batch_size: int = 32


def backbone_and_masks(
    segmentation: FrozenSegmentation, rgb: Tensor, spec: CacheSpec
) -> tuple[Tensor, Tensor]:
    """RGB (N, 3, H, W) in [0, 1] -> (pooled backbone features, confidence masks).

    One pass of the network gives both: the backbone's last stage and the head's logits, the
    logits resized to ``mask_size`` before the softmax (what the network's own forward does
    at the frame size).
    """
    net = segmentation.net
    model = net.model
    with torch.no_grad():
        stages = model.backbone((rgb - net.mean) / net.std)
        if "high" in stages:  # LR-ASPP: low + high stages
            high = stages["high"]
            logits = model.classifier(stages)
        else:  # DeepLabV3: one "out" stage
            high = stages["out"]
            logits = model.classifier(high)
        width, height = spec.mask_size
        logits = F.interpolate(logits, size=(height, width), mode="bilinear", align_corners=False)
        grid_w, grid_h = spec.feature_grid
        features = F.adaptive_avg_pool2d(high, (grid_h, grid_w))
    return features, logits.softmax(dim=1)


class FlowEstimator:
    """Dense optical flow between consecutive frames, pooled to the mask grid."""

    def __init__(self, mask_size: tuple[int, int], rate_hz: float = 10.0) -> None:
        self.mask_size = mask_size
        self.rate_hz = rate_hz
        self.dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)

    def __call__(self, previous: np.ndarray | None, current: np.ndarray) -> np.ndarray:
        """Grey frames (H, W) uint8 -> (2, mh, mw) flow in frame widths per second."""
        width, height = self.mask_size
        if previous is None:
            return np.zeros((2, height, width), np.float16)
        flow = self.dis.calc(previous, current, None)
        flow = cv2.resize(flow, (width, height), interpolation=cv2.INTER_AREA)
        flow *= self.rate_hz / current.shape[1]
        return flow.transpose(2, 0, 1).astype(np.float16)


def label_masks(label: np.ndarray, num_classes: int, mask_size: tuple[int, int]) -> np.ndarray:
    """(num_classes, mh, mw) uint8: each class's share of a label image's pixels (class ids;
    void and unknown ids count for none) per cell of ``mask_size`` (width, height), x 255."""
    one_hot = (label[..., None] == np.arange(num_classes, dtype=label.dtype)).astype(np.float32)
    shares = cv2.resize(one_hot, tuple(mask_size), interpolation=cv2.INTER_AREA)
    return (
        np.round(shares.reshape(mask_size[1], mask_size[0], num_classes) * 255.0)
        .astype(np.uint8)
        .transpose(2, 0, 1)
    )


def _read_rgb(path: Path, size: tuple[int, int]) -> np.ndarray | None:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    if (bgr.shape[1], bgr.shape[0]) != tuple(size):
        bgr = cv2.resize(bgr, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def cache_route(
    rows: pd.DataFrame,
    root: Path,
    segmentation: FrozenSegmentation,
    spec: CacheSpec,
    out: Path,
    only: set[tuple[int, int]] | None = None,
) -> dict[str, int]:
    """Write one route's arrays; return frame counts (cached, skipped unreadable, label images
    missing). ``only``: the (chapter, frame) pairs to cache, else every ``frame_step``-th
    frame."""
    rows = rows.sort_values(["chapter", "frame"], kind="stable")
    flow = FlowEstimator(spec.mask_size)
    kept: list[tuple[int, int]] = []
    features, masks, flows = [], [], []
    with_labels = CAMERA_FRONT_LABEL in rows and rows[CAMERA_FRONT_LABEL].notna().any()
    oracle: list[np.ndarray] = []
    labels_missing = 0
    pending: list[np.ndarray] = []
    previous: tuple[int, int, np.ndarray] | None = None  # chapter, frame, grey
    skipped = 0

    def run_network() -> None:
        if not pending:
            return
        rgb = torch.from_numpy(np.stack(pending)).permute(0, 3, 1, 2).float().div_(255.0)
        pooled, confidence = backbone_and_masks(segmentation, rgb, spec)
        features.append(pooled.half().numpy())
        masks.append((confidence * 255.0).round_().to(torch.uint8).numpy())
        pending.clear()

    chapters, numbers = rows["chapter"].to_numpy(), rows["frame"].to_numpy()
    wanted = numbers % spec.frame_step == 0
    if only is not None:
        wanted &= np.array(
            [(int(c), int(f)) in only for c, f in zip(chapters, numbers, strict=True)]
        )
    # the frame before a cached one is read too: the flow needs it
    needed = wanted | np.r_[wanted[1:], False]
    for i in np.flatnonzero(needed):
        chapter, frame, camera = int(chapters[i]), int(numbers[i]), rows[CAMERA_FRONT].iat[i]
        rgb = _read_rgb(root / str(camera), spec.image_size) if isinstance(camera, str) else None
        if rgb is None:
            skipped += int(wanted[i])
            previous = None
            continue
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        follows = previous is not None and previous[:2] == (chapter, frame - 1)
        if not wanted[i]:
            previous = (chapter, frame, grey)
            continue
        flows.append(flow(previous[2] if follows else None, grey))
        previous = (chapter, frame, grey)
        kept.append((chapter, frame))
        if with_labels:  # a missing label image: no class anywhere (counted)
            label_file = rows[CAMERA_FRONT_LABEL].iat[i]
            label = cv2.imread(str(root / str(label_file)), cv2.IMREAD_UNCHANGED)
            if label is None or label.ndim != 2:
                labels_missing += 1
                label = np.full((spec.image_size[1], spec.image_size[0]), 255, np.uint8)
            oracle.append(label_masks(label, segmentation.num_classes, spec.mask_size))
        pending.append(rgb)
        if len(pending) == spec.batch_size:
            run_network()
    run_network()
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "frames.npy", np.asarray(kept, dtype=np.int64).reshape(-1, 2))
    empty_masks = (0, segmentation.num_classes, spec.mask_size[1], spec.mask_size[0])
    np.save(out / "features.npy", np.concatenate(features) if features else np.zeros((0,)))
    np.save(out / "masks.npy", np.concatenate(masks) if masks else np.zeros(empty_masks, np.uint8))
    np.save(out / "flow.npy", np.stack(flows) if flows else np.zeros((0, 2), np.float16))
    if with_labels:
        stacked = np.stack(oracle) if oracle else np.zeros(empty_masks, np.uint8)
        np.save(out / f"{ORACLE_ARRAY}.npy", stacked)
    return {"frames": len(kept), "skipped": skipped, "labels_missing": labels_missing}


def write_cache(
    recordings: Path | str,
    out_dir: Path | str,
    segmentation: FrozenSegmentation,
    spec: CacheSpec = CacheSpec(),
    routes: Sequence[str] | None = None,
    only: Mapping[str, set[tuple[int, int]]] | None = None,
) -> dict[str, Any]:
    """Cache every ``frame_step``-th frame of every route (or of ``routes``) under
    ``recordings``; with ``only`` (route -> (chapter, frame) pairs) just those."""
    started = time.perf_counter()
    root = Path(recordings)
    table, _ = read_recordings(root, image_check="none")
    if routes:
        missing = sorted(set(routes) - set(table["route"]))
        if missing:
            raise ValueError(f"routes {missing} not found under {root}")
        table = table[table["route"].isin(set(routes))]
    per_route = {}
    with atomic_dir(out_dir) as tmp:
        for route, rows in table.groupby("route", sort=True):
            wanted = None if only is None else only.get(str(route), set())
            per_route[str(route)] = cache_route(
                rows, root, segmentation, spec, tmp / str(route), wanted
            )
            log.info("perception %s: %s", route, per_route[str(route)])
        frames = sum(r["frames"] for r in per_route.values())
        elapsed = time.perf_counter() - started
        info = {
            "spec": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(spec).items()},
            "network": segmentation.arch,
            "feature_channels": _feature_channels(segmentation, spec),
            "num_classes": segmentation.num_classes,
            "routes": per_route,
            "frames": frames,
            "skipped": sum(r["skipped"] for r in per_route.values()),
            "seconds": round(elapsed, 1),
            "frames_per_s": round(frames / max(elapsed, 1e-9), 1),
        }
        write_json(info, tmp / CACHE_FILE)
    return info


def _feature_channels(segmentation: FrozenSegmentation, spec: CacheSpec) -> int:
    width, height = spec.image_size
    probe = torch.zeros(1, 3, height, width)
    return int(backbone_and_masks(segmentation, probe, spec)[0].shape[1])


def perception_stage(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The DVC stage: the segmentation stage's network over every recorded frame."""
    checkpoint = Path(cfg["segmentation_checkpoint"])
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint} not found: run the segmentation stage first")
    if cfg.get("num_threads"):
        torch.set_num_threads(int(cfg["num_threads"]))
    spec = CacheSpec(
        image_size=tuple(cfg["image_size"]),
        feature_grid=tuple(cfg["feature_grid"]),
        mask_size=tuple(cfg["mask_size"]),
        frame_step=int(cfg.get("frame_step", 1)),
        batch_size=int(cfg["batch_size"]),
    )
    segmentation = load_segmentation(checkpoint)
    only = frames_of_samples(cfg["samples_dir"]) if cfg.get("samples_dir") else None
    return write_cache(
        cfg["recordings"], cfg["out_dir"], segmentation, spec, cfg.get("routes"), only
    )


def frames_of_samples(samples_dir: Path | str) -> dict[str, set[tuple[int, int]]]:
    """Route -> the (chapter, frame) pairs the sample index's samples read (K each)."""
    folder = Path(samples_dir)
    info = json.loads((folder / "index.json").read_text())
    history, stride = int(info["spec"]["history"]), int(info["spec"]["stride"])
    frames: dict[str, set[tuple[int, int]]] = {}
    for split in ("train", "val", "test"):
        with (folder / split / "meta.jsonl").open() as f:
            for line in f:
                meta = json.loads(line)
                pairs = frames.setdefault(str(meta["route"]), set())
                for k in range(history):
                    pairs.add((int(meta["chapter"]), int(meta["frame"]) - k * stride))
    return frames


class PerceptionCache:
    """Reads the cached arrays of a frame history (memory-mapped, opened lazily per process,
    so that DataLoader workers each open their own maps)."""

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)
        info = self.folder / CACHE_FILE
        if not info.is_file():
            raise FileNotFoundError(f"{info} not found: run the perception stage first")
        self.info = json.loads(info.read_text())
        self._routes: dict[str, tuple[dict[tuple[int, int], int], dict[str, np.ndarray]]] = {}

    @property
    def feature_shape(self) -> tuple[int, int, int]:
        grid_w, grid_h = self.info["spec"]["feature_grid"]
        return int(self.info["feature_channels"]), int(grid_h), int(grid_w)

    @property
    def frame_step(self) -> int:
        return int(self.info["spec"].get("frame_step", 1))

    @property
    def mask_shape(self) -> tuple[int, int]:
        width, height = self.info["spec"]["mask_size"]
        return int(height), int(width)

    def _route(self, route: str) -> tuple[dict[tuple[int, int], int], dict[str, np.ndarray]]:
        if route not in self._routes:
            folder = self.folder / route
            if not (folder / "frames.npy").is_file():
                raise KeyError(f"route {route!r} is not in the perception cache {self.folder}")
            frames = np.load(folder / "frames.npy")
            index = {(int(c), int(f)): i for i, (c, f) in enumerate(frames)}
            names = [
                *ARRAYS,
                *([ORACLE_ARRAY] if (folder / f"{ORACLE_ARRAY}.npy").is_file() else []),
            ]
            arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r") for name in names}
            self._routes[route] = (index, arrays)
        return self._routes[route]

    def has(self, meta: Mapping[str, Any], frames: Sequence[int]) -> bool:
        """Whether every one of ``frames`` of the sample's route and chapter is cached."""
        try:
            index, _ = self._route(str(meta["route"]))
        except KeyError:
            return False
        chapter = int(meta["chapter"])
        return all((chapter, int(f)) in index for f in frames)

    def read(
        self, route: str, chapter: int, frames: Sequence[int], names: Sequence[str]
    ) -> dict[str, np.ndarray]:
        """``names`` (of :data:`ARRAYS`) for the given frames of one chapter, stacked (K, ...).

        A frame the cache lacks (its image was unreadable) raises ``KeyError``, which the
        DataModule counts and skips like any unreadable sample.
        """
        index, arrays = self._route(route)
        absent = sorted(set(names) - set(arrays))
        if absent:
            raise ValueError(
                f"{route}: the perception cache {self.folder} has no {absent} (label masks "
                "need recordings with label images)"
            )
        try:
            rows = [index[(int(chapter), int(f))] for f in frames]
        except KeyError as error:
            raise KeyError(f"{route} chapter {chapter}: frame {error} not in the cache") from None
        return {name: np.ascontiguousarray(arrays[name][rows]) for name in names}
