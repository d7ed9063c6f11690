"""The ``segmentation`` stage: train the 19-class network on the embedded world, score it on
held-out routes, and write ``model.pt`` + ``metrics.json`` (both atomically).

``train_segmentation(cfg)`` takes the composed ``conf/segmentation.yaml`` (or an equivalent
mapping) and returns the metrics it wrote. For real data, whose frames have no label images,
set ``recordings: null``, ``train.epochs: 0`` and ``model.init_weights`` to a local
Cityscapes-trained state dict: the stage then only converts it into the checkpoint format the
driving models load.
"""

from __future__ import annotations

import itertools
import logging
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning as L
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader

from semdrive.contracts import NUM_CLASSES
from semdrive.errors import one_handler_per_record
from semdrive.io import write_json
from semdrive.perception.segmentation import (
    SegmentationFrames,
    SegmentationModule,
    SegmentationNet,
    build_network,
    class_weights,
    evaluate_segmentation,
    recalibrate_batchnorm,
    recording_frames,
    routes_under,
    save_checkpoint,
    set_batchnorm_momentum,
    split_routes,
)
from semdrive.recording.reader import read_recordings

log = logging.getLogger(__name__)

MODEL_FILE = "model.pt"
METRICS_FILE = "metrics.json"


def _image_size(data: DictConfig) -> tuple[int, int] | None:
    width, height = data.get("image_width"), data.get("image_height")
    return (int(width), int(height)) if width and height else None


def _optional_list(value: Any) -> list[str] | None:
    return None if value is None else [str(v) for v in value]


def _fit(
    module: SegmentationModule,
    train_set: SegmentationFrames,
    val_set: SegmentationFrames | None,
    cfg: DictConfig,
) -> float:
    """Run the Lightning fit loop; returns the wall time in seconds."""
    one_handler_per_record()
    train = cfg.train
    generator = torch.Generator().manual_seed(int(cfg.seed))
    train_loader = DataLoader(
        train_set,
        batch_size=int(train.batch_size),
        shuffle=True,
        drop_last=len(train_set) > int(train.batch_size),  # no 1-image BatchNorm batches
        generator=generator,
        num_workers=int(train.get("num_workers", 0)),
    )
    val_loader = (
        DataLoader(val_set, batch_size=int(cfg.eval.batch_size), shuffle=False)
        if val_set is not None
        else None
    )
    trainer = L.Trainer(
        max_epochs=int(train.epochs),
        accelerator=str(train.get("accelerator", "cpu")),
        devices=1,
        precision=train.get("precision", "32-true"),
        deterministic=train.get("deterministic", True),
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=bool(train.get("progress_bar", True)),
        enable_model_summary=False,
        num_sanity_val_steps=0,
        check_val_every_n_epoch=1,
        limit_val_batches=1.0 if val_loader is not None else 0,
    )
    start = time.perf_counter()
    with warnings.catch_warnings():
        # Frames are in memory (no workers needed); validation is optional; the pytree notice
        # is Lightning's own business with this torch version.
        for message in ("does not have many workers", "no `val_dataloader`", "LeafSpec"):
            warnings.filterwarnings("ignore", message=f".*{message}.*")
        trainer.fit(module, train_loader, val_loader)
    return time.perf_counter() - start


def _device(cfg: DictConfig) -> torch.device:
    """Where precise BN and evaluation run: the GPU when training may use one."""
    on_cpu = str(cfg.train.get("accelerator", "cpu")) == "cpu"
    return torch.device("cuda" if torch.cuda.is_available() and not on_cpu else "cpu")


def _recalibrate(net: torch.nn.Module, train_set: SegmentationFrames, cfg: DictConfig) -> int:
    """Precise BN over (unaugmented) training frames."""
    batches = int(cfg.train.get("precise_bn_batches") or 0)
    if batches <= 0:
        return 0
    generator = torch.Generator().manual_seed(int(cfg.seed) + 1)
    loader = DataLoader(
        train_set, batch_size=int(cfg.train.batch_size), shuffle=True, generator=generator
    )
    device = _device(cfg)
    net.to(device)
    return recalibrate_batchnorm(net, itertools.islice(loader, batches), device=device)


def _frames(
    cfg: DictConfig,
    table: pd.DataFrame,
    routes: tuple[str, ...],
    stride: int,
    image_size: tuple[int, int] | None,
) -> SegmentationFrames | None:
    refs = recording_frames(
        cfg.recordings,
        routes,
        frame_stride=stride,
        max_frames_per_route=cfg.data.get("max_frames_per_route"),
        table=table,
    )
    return SegmentationFrames(refs, image_size) if refs else None


def _train(
    net: SegmentationNet,
    train_set: SegmentationFrames,
    val_set: SegmentationFrames | None,
    cfg: DictConfig,
) -> dict[str, Any]:
    """Fit, then precise BN; returns what the metrics record about the training."""
    train = cfg.train
    weights = class_weights(train_set.class_pixel_counts(), train.get("class_weights"))
    if train.get("bn_momentum"):
        set_batchnorm_momentum(net, float(train.bn_momentum))
    module = SegmentationModule(
        net,
        lr=float(train.lr),
        weight_decay=float(train.weight_decay),
        weights=weights,
        flip_p=float(train.flip_p),
        jitter=float(train.colour_jitter),
        warmup_fraction=float(train.warmup_fraction),
    )
    width, height = train_set.image_size
    log.info(
        "training %s on %d frames (%dx%d) for %d epochs",
        net.arch,
        len(train_set),
        width,
        height,
        int(train.epochs),
    )
    seconds = _fit(module, train_set, val_set, cfg)
    start = time.perf_counter()
    precise = _recalibrate(net, train_set, cfg)
    seconds += time.perf_counter() - start
    return {
        "train_frames": len(train_set),
        "val_frames": len(val_set) if val_set is not None else 0,
        "train_time_s": round(seconds, 1),
        "train_images_per_s": round(int(train.epochs) * len(train_set) / seconds, 1),
        "class_weights": str(train.get("class_weights") or "none"),
        "precise_bn_batches": precise,
        "history": module.history,
    }


def train_segmentation(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    """Train (or import), score on the held-out routes, write ``model.pt`` and ``metrics.json``.

    Returns the metrics: the route split, per-class and mean IoU on the test routes (and on
    the validation routes when ``train.validate``), training time and speed, image size,
    epochs and the per-epoch history.
    """
    cfg = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(dict(cfg))
    out_dir = Path(cfg.out_dir)
    image_size = _image_size(cfg.data)
    epochs = int(cfg.train.epochs)
    previous_threads = torch.get_num_threads()
    previous_deterministic = torch.are_deterministic_algorithms_enabled()
    previous_warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    if cfg.train.get("num_threads"):
        torch.set_num_threads(int(cfg.train.num_threads))
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    try:
        net = build_network(
            str(cfg.model.arch),
            NUM_CLASSES,
            pretrained_backbone=cfg.model.get("pretrained_backbone"),
            init_weights=cfg.model.get("init_weights"),
        )
        metrics: dict[str, Any] = {
            "arch": net.arch,
            "seed": int(cfg.seed),
            "epochs": epochs,
            "threads": torch.get_num_threads(),
        }
        held_out: dict[str, SegmentationFrames | None] = {}
        if cfg.get("recordings"):
            table, _report = read_recordings(cfg.recordings, image_check="none")
            route_maps = routes_under(cfg.recordings)
            split = split_routes(
                list(route_maps),
                val_routes=_optional_list(cfg.split.get("val_routes")),
                test_routes=_optional_list(cfg.split.get("test_routes")),
                route_maps=route_maps,
            )
            log.info("route split %s", split.as_dict())
            metrics["split"] = split.as_dict()
            eval_stride = int(cfg.data.get("eval_frame_stride") or cfg.data.frame_stride)
            held_out["test"] = _frames(cfg, table, split.test, eval_stride, image_size)
            if cfg.train.get("validate"):
                held_out["val"] = _frames(cfg, table, split.val, eval_stride, image_size)
            if epochs > 0:
                train_set = _frames(cfg, table, split.train, int(cfg.data.frame_stride), image_size)
                if train_set is None:
                    raise ValueError(f"no labelled frames in the training routes {split.train}")
                image_size = train_set.image_size
                metrics |= _train(net, train_set, held_out.get("val"), cfg)
        elif epochs > 0:
            raise ValueError("train.epochs > 0 needs recordings with label images")
        metrics["image_width"], metrics["image_height"] = image_size or (None, None)
        device = _device(cfg)
        for name, frames in held_out.items():
            if frames is None:
                continue
            start = time.perf_counter()
            metrics[name] = evaluate_segmentation(
                net.to(device), frames, batch_size=int(cfg.eval.batch_size), device=device
            )
            metrics[f"{name}_eval_time_s"] = round(time.perf_counter() - start, 1)
            log.info(
                "%s routes: mean IoU %.3f on %d frames",
                name,
                metrics[name]["mean_iou"],
                len(frames),
            )
        save_checkpoint(net.cpu(), out_dir / MODEL_FILE, image_size=image_size, metrics=metrics)
        write_json(metrics, out_dir / METRICS_FILE)
        return metrics
    finally:
        torch.set_num_threads(previous_threads)
        torch.use_deterministic_algorithms(previous_deterministic, warn_only=previous_warn_only)
