"""The 19-class semantic segmentation network whose confidence masks the attention model promotes.

The paper (section IV, "Front-Camera Attention Module") takes a segmentation network trained
on Cityscapes, removes its argmax and feeds the 19 softmax confidence masks CM_i to the driving
model. Here the network is torchvision's LR-ASPP MobileNetV3-Large (fast on a CPU) or
DeepLabV3-MobileNetV3-Large, trained on the embedded world's label images (the renderer writes
the same 19 Cityscapes train ids), or loaded from a Cityscapes-trained state dict for real data.

Pieces, each usable alone:

* :class:`SegmentationNet`: RGB in [0, 1] -> logits; ImageNet input normalisation inside, so
  callers never normalise and an ImageNet backbone file fits as is.
* :class:`FrozenSegmentation`: what the driving models hold. Always in eval mode (a driving
  model's ``.train()`` cannot switch its BatchNorm to batch statistics), no trainable
  parameters, forward under ``no_grad``.
* :func:`load_segmentation`: our checkpoint, a Lightning checkpoint, or a plain torchvision
  state dict (e.g. Cityscapes-trained) from a local file; ``None`` gives random weights.
* :class:`SegmentationFrames`: camera frames + label images of chosen routes, decoded once
  into memory (small images; epochs then cost no decoding).
* :func:`split_routes`: held-out routes, never frames.
* :class:`SegmentationModule`: the LightningModule that trains the net alone (cross-entropy
  with ``ignore_index=255``, optional class weights, flip + colour-jitter augmentation).
* :func:`evaluate_segmentation`: per-class IoU (torchmetrics) on held-out frames.
"""

from __future__ import annotations

import contextlib
import logging
import math
import pickle
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import lightning as L
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset
from torchmetrics.classification import MulticlassJaccardIndex
from torchvision.models.segmentation import (
    deeplabv3_mobilenet_v3_large,
    lraspp_mobilenet_v3_large,
)

from semdrive.contracts import CITYSCAPES_CLASSES, NUM_CLASSES, VOID
from semdrive.io import atomic_path
from semdrive.recording.reader import list_routes, read_recordings, route_info
from semdrive.recording.schema import CAMERA_FRONT, CAMERA_FRONT_LABEL, is_recovery_route

log = logging.getLogger(__name__)

Arch = Literal["lraspp_mobilenet_v3_large", "deeplabv3_mobilenet_v3_large"]
ARCHS: tuple[str, ...] = ("lraspp_mobilenet_v3_large", "deeplabv3_mobilenet_v3_large")
DEFAULT_ARCH: Arch = "lraspp_mobilenet_v3_large"
CHECKPOINT_FORMAT = "semdrive-segmentation"
CHECKPOINT_VERSION = 1
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# --------------------------------------------------------------------------- network


def _torchvision_model(arch: str, num_classes: int) -> nn.Module:
    """Build with random weights: nothing may be downloaded at run time."""
    if arch == "lraspp_mobilenet_v3_large":
        return lraspp_mobilenet_v3_large(
            weights=None, weights_backbone=None, num_classes=num_classes
        )
    if arch == "deeplabv3_mobilenet_v3_large":
        return deeplabv3_mobilenet_v3_large(
            weights=None, weights_backbone=None, num_classes=num_classes, aux_loss=False
        )
    raise ValueError(f"unknown segmentation arch {arch!r}; choose one of {ARCHS}")


class SegmentationNet(nn.Module):
    """RGB (N, 3, H, W) in [0, 1] -> logits (N, num_classes, H, W), any H and W."""

    def __init__(self, arch: str = DEFAULT_ARCH, num_classes: int = NUM_CLASSES) -> None:
        super().__init__()
        self.arch = arch
        self.num_classes = num_classes
        self.model = _torchvision_model(arch, num_classes)
        # Not persistent: the normalisation is part of the architecture, not of the weights.
        mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)

    def forward(self, rgb: Tensor) -> Tensor:
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"expected RGB of shape (N, 3, H, W), got {tuple(rgb.shape)}")
        return self.model((rgb - self.mean) / self.std)["out"]


def _strip_prefix(state: Mapping[str, Tensor], expected: Iterable[str]) -> dict[str, Tensor]:
    """Drop wrapper prefixes (``module.``, ``model.``, ``net.model.`` ...) so keys match ours."""
    expected = set(expected)
    best: dict[str, Tensor] = dict(state)
    best_hits = len(expected.intersection(best))
    for prefix in ("module.", "model.", "net.model.", "net.", "module.model."):
        stripped = {k.removeprefix(prefix): v for k, v in state.items()}
        hits = len(expected.intersection(stripped))
        if hits > best_hits:
            best, best_hits = stripped, hits
    return best


def _load_file(path: Path | str) -> Any:
    """``torch.load`` of tensors and plain containers only: a checkpoint is data, not code."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise ValueError(
            f"{path} holds Python objects besides weights (e.g. a training script's arguments); "
            "save its state dict alone, e.g. torch.save(checkpoint['model'], 'weights.pth')"
        ) from error


def _unwrap_state_dict(obj: Any) -> Mapping[str, Tensor]:
    """A state dict, possibly inside ``{"state_dict": ...}`` or ``{"model": ...}``."""
    for key in ("state_dict", "model", "model_state"):
        if isinstance(obj, Mapping) and isinstance(obj.get(key), Mapping):
            return obj[key]
    if isinstance(obj, Mapping) and all(isinstance(v, Tensor) for v in obj.values()):
        return obj
    raise ValueError("file holds no state dict")


def load_weights_into(net: SegmentationNet, state: Mapping[str, Tensor]) -> None:
    """Load a torchvision-style segmentation state dict; every weight must fit (strict)."""
    expected = net.model.state_dict().keys()
    state = _strip_prefix(state, expected)
    # Cityscapes DeepLab checkpoints often carry an auxiliary head that the net has not got.
    state = {k: v for k, v in state.items() if not k.startswith("aux_classifier.")}
    missing, unexpected = net.model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(
            f"state dict does not fit {net.arch} with {net.num_classes} classes: "
            f"{len(missing)} missing (e.g. {missing[:3]}), "
            f"{len(unexpected)} unexpected (e.g. {unexpected[:3]})"
        )


def load_backbone_weights(net: SegmentationNet, path: Path | str) -> None:
    """ImageNet MobileNetV3-Large weights (torchvision layout) from a local file into the backbone.

    The segmentation backbones are ``mobilenet_v3_large(dilated=True).features``; dilation
    changes no weight shapes, so the classifier's ``features.*`` weights fit as they are.
    """
    state = _unwrap_state_dict(_load_file(path))
    state = _strip_prefix(state, (f"features.{k}" for k in net.model.backbone.state_dict()))
    features = {
        k.removeprefix("features."): v for k, v in state.items() if k.startswith("features.")
    }
    backbone = net.model.backbone
    missing, _unused = backbone.load_state_dict(features, strict=False)
    if missing:
        raise ValueError(f"{path}: not a MobileNetV3-Large backbone, missing {missing[:3]}")
    log.info("backbone weights from %s", path)


def build_network(
    arch: str = DEFAULT_ARCH,
    num_classes: int = NUM_CLASSES,
    *,
    pretrained_backbone: Path | str | None = None,
    init_weights: Path | str | None = None,
) -> SegmentationNet:
    """A trainable net: random, or from a local ImageNet backbone / full segmentation state dict."""
    net = SegmentationNet(arch, num_classes)
    if pretrained_backbone:
        load_backbone_weights(net, pretrained_backbone)
    if init_weights:
        load_weights_into(net, _read_any_checkpoint(init_weights, arch, num_classes)[0])
        log.info("segmentation weights from %s", init_weights)
    return net


class FrozenSegmentation(nn.Module):
    """The frozen segmentation network the driving models hold: no gradients, never trained.

    ``train(mode)`` is overridden to stay in eval mode, so a driving model's ``.train()``
    neither switches BatchNorm to batch statistics nor updates its running averages.
    """

    def __init__(self, net: SegmentationNet, *, image_size: tuple[int, int] | None = None) -> None:
        super().__init__()
        self.net = net
        self.image_size = image_size  # (width, height) the weights were trained at, if known
        self.net.requires_grad_(False)
        super().train(False)

    @property
    def arch(self) -> str:
        return self.net.arch

    @property
    def num_classes(self) -> int:
        return self.net.num_classes

    @property
    def class_names(self) -> tuple[str, ...]:
        return CITYSCAPES_CLASSES if self.num_classes == NUM_CLASSES else ()

    def train(self, mode: bool = True) -> FrozenSegmentation:
        return super().train(False)

    def forward(self, rgb: Tensor) -> Tensor:
        """RGB (N, 3, H, W) float in [0, 1] -> logits (N, 19, H, W)."""
        with torch.no_grad():
            return self.net(rgb)

    def confidence_masks(self, rgb: Tensor) -> Tensor:
        """The paper's confidence masks CM: softmax over the classes, (N, 19, H, W)."""
        return torch.softmax(self.forward(rgb), dim=1)


# --------------------------------------------------------------------------- checkpoints


def save_checkpoint(
    net: SegmentationNet,
    path: Path | str,
    *,
    image_size: tuple[int, int] | None = None,
    metrics: Mapping[str, Any] | None = None,
) -> Path:
    """Write the weights and what is needed to rebuild the net; atomic (temp file + rename)."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "arch": net.arch,
        "num_classes": net.num_classes,
        "class_names": list(CITYSCAPES_CLASSES[: net.num_classes]),
        "image_size": list(image_size) if image_size else None,
        "input_normalisation": {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)},
        "state_dict": {k: v.detach().cpu() for k, v in net.model.state_dict().items()},
        "metrics": dict(metrics or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def _read_any_checkpoint(
    path: Path | str, arch: str | None, num_classes: int
) -> tuple[Mapping[str, Tensor], str, int, tuple[int, int] | None]:
    """(state dict, arch, classes, trained image size) from our format or a foreign state dict."""
    obj = _load_file(path)
    if isinstance(obj, Mapping) and obj.get("format") == CHECKPOINT_FORMAT:
        if arch is not None and arch != obj["arch"]:
            raise ValueError(f"{path} holds a {obj['arch']} network, not {arch}")
        size = tuple(obj["image_size"]) if obj.get("image_size") else None
        return obj["state_dict"], obj["arch"], int(obj["num_classes"]), size  # type: ignore[return-value]
    return _unwrap_state_dict(obj), arch or DEFAULT_ARCH, num_classes, None


def load_segmentation(
    checkpoint: Path | str | None,
    *,
    arch: str | None = None,
    num_classes: int = NUM_CLASSES,
    device: torch.device | str = "cpu",
) -> FrozenSegmentation:
    """The frozen network from a local file, or with random weights when ``checkpoint`` is None.

    ``checkpoint`` is the ``segmentation`` stage's ``model.pt``, a Lightning checkpoint of
    :class:`SegmentationModule`, or a plain torchvision state dict (for real data: a
    Cityscapes-trained LR-ASPP / DeepLabV3-MobileNetV3 with the 19 train ids; ``arch`` names
    which, default LR-ASPP). Random weights (``None`` or no such file: nothing is downloaded)
    only make sense for tests and plumbing.
    """
    if checkpoint is None or not Path(checkpoint).is_file():
        log.warning(
            "no segmentation checkpoint %s: random weights, its masks carry no information",
            checkpoint,
        )
        net = SegmentationNet(arch or DEFAULT_ARCH, num_classes)
        return FrozenSegmentation(net).to(device)
    state, arch, num_classes, size = _read_any_checkpoint(checkpoint, arch, num_classes)
    net = SegmentationNet(arch, num_classes)
    load_weights_into(net, state)
    return FrozenSegmentation(net, image_size=size).to(device)


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class RouteSplit:
    """Route names of each split; a route is in exactly one."""

    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]

    def as_dict(self) -> dict[str, list[str]]:
        return {"train": list(self.train), "val": list(self.val), "test": list(self.test)}


_ROUTE_NUMBER = re.compile(r"_\d+$")


def route_map_source(route_dir: Path) -> str:
    """The map a route was driven on (``route.json``), else its name without ``_NN``."""
    try:
        return str(route_info(route_dir)["map"])
    except (OSError, KeyError, ValueError):
        return _ROUTE_NUMBER.sub("", route_dir.name)


def split_routes(
    routes: Sequence[str],
    *,
    val_routes: Sequence[str] | None = None,
    test_routes: Sequence[str] | None = None,
    route_maps: Mapping[str, str] | None = None,
) -> RouteSplit:
    """Held-out routes: the given lists, or the rule "last routes of each map source".

    The rule sorts each map source's recorded routes (never a recovery stream) by name and
    holds out the last for test and, where a source has three or more, the one before for
    validation, so both splits see every kind of scenery the world has. If no source has two
    routes, the last route overall is the test route. An explicit list replaces the rule's
    choice for that split only.
    """
    routes = sorted(routes)
    maps = route_maps or {r: _ROUTE_NUMBER.sub("", r) for r in routes}
    groups: dict[str, list[str]] = {}
    recorded = [r for r in routes if not is_recovery_route(r)]  # a recovery stream only trains
    for route in recorded:
        groups.setdefault(maps.get(route, route), []).append(route)
    rule_val = [g[-2] for g in groups.values() if len(g) >= 3]
    rule_test = [g[-1] for g in groups.values() if len(g) >= 2]
    if not rule_test and len(recorded) >= 2:
        rule_test = [recorded[-1]]
    val = list(val_routes) if val_routes is not None else rule_val
    test = list(test_routes) if test_routes is not None else rule_test
    unknown = sorted(set(val + test) - set(routes))
    if unknown:
        raise ValueError(f"held-out routes {unknown} are not among the recordings {routes}")
    overlap = sorted(set(val) & set(test))
    if overlap:
        raise ValueError(f"routes {overlap} are in both the validation and the test split")
    train = [r for r in routes if r not in set(val) | set(test)]
    if not train:
        raise ValueError(f"no route left for training among {routes}")
    return RouteSplit(tuple(train), tuple(sorted(val)), tuple(sorted(test)))


@dataclass(frozen=True)
class FrameRef:
    """One labelled camera frame: absolute paths of the JPEG and of its label PNG."""

    route: str
    chapter: int
    frame: int
    camera: Path
    label: Path


def recording_frames(
    root: Path | str,
    routes: Iterable[str],
    *,
    frame_stride: int = 1,
    max_frames_per_route: int | None = None,
    table: pd.DataFrame | None = None,
) -> list[FrameRef]:
    """Every ``frame_stride``-th labelled frame of each route (consecutive 10 Hz frames differ
    little, so a stride keeps the variety at a fraction of the cost). Frames whose camera or
    label file is missing are skipped and counted in the log, never silently. ``table`` is
    ``read_recordings(root)``'s table when the caller has read it already."""
    root = Path(root)
    wanted = set(routes)
    if not wanted:
        return []
    if table is None:
        table, _report = read_recordings(root, image_check="none")
    table = table[table["route"].isin(wanted)]
    if CAMERA_FRONT_LABEL not in table:
        raise ValueError(f"{root}: the recordings have no {CAMERA_FRONT_LABEL} column (labels)")
    table = table.sort_values(["route", "chapter", "frame"], kind="stable")
    refs: list[FrameRef] = []
    skipped = 0
    for route, rows in table.groupby("route", sort=True):
        picked = rows.iloc[:: max(1, int(frame_stride))]
        if max_frames_per_route:
            picked = picked.iloc[: int(max_frames_per_route)]
        for row in picked.itertuples(index=False):
            label = getattr(row, CAMERA_FRONT_LABEL)
            camera = getattr(row, CAMERA_FRONT)
            if not isinstance(label, str) or not label or not isinstance(camera, str):
                skipped += 1
                continue
            ref = FrameRef(
                str(route), int(row.chapter), int(row.frame), root / camera, root / label
            )
            if not (ref.camera.is_file() and ref.label.is_file()):
                skipped += 1
                continue
            refs.append(ref)
    missing = wanted - set(table["route"])
    if missing:
        raise ValueError(f"routes {sorted(missing)} not found under {root}")
    if skipped:
        log.warning("%d frames without a camera image or label image skipped", skipped)
    return refs


def read_frame(
    ref: FrameRef, image_size: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8 (H, W, 3), train ids uint8 (H, W)), resized to ``image_size`` = (W, H).

    Label values outside the 19 classes become void (255), so a stray id can never index a
    class that does not exist.
    """
    bgr = cv2.imread(str(ref.camera), cv2.IMREAD_COLOR)
    labels = cv2.imread(str(ref.label), cv2.IMREAD_UNCHANGED)
    if bgr is None or labels is None:
        raise OSError(f"cannot decode {ref.camera} or {ref.label}")
    if labels.ndim == 3:
        labels = labels[..., 0]
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if image_size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(image_size):
        rgb = cv2.resize(rgb, tuple(image_size), interpolation=cv2.INTER_AREA)
    if (labels.shape[1], labels.shape[0]) != (rgb.shape[1], rgb.shape[0]):
        size = (rgb.shape[1], rgb.shape[0])
        labels = cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
    labels = labels.astype(np.uint8)
    labels[labels >= NUM_CLASSES] = VOID
    return rgb, labels


class SegmentationFrames(Dataset[tuple[Tensor, Tensor]]):
    """Labelled frames decoded once into memory: items are (RGB uint8 (3, H, W), ids long (H, W)).

    160x90 frames take 58 kB each with their labels, so a few thousand fit easily; uint8 in
    memory, float only per batch.
    """

    def __init__(self, frames: Sequence[FrameRef], image_size: tuple[int, int] | None = None):
        self.frames = list(frames)
        if not self.frames:
            raise ValueError("no labelled frames")
        decoded = [read_frame(ref, image_size) for ref in self.frames]
        shapes = {rgb.shape for rgb, _ in decoded}
        if len(shapes) != 1:
            raise ValueError(f"frames of different sizes {shapes}: set an image size")
        self.rgb = torch.from_numpy(np.stack([rgb for rgb, _ in decoded])).permute(0, 3, 1, 2)
        self.labels = torch.from_numpy(np.stack([lab for _, lab in decoded]))
        self.image_size = (int(self.rgb.shape[3]), int(self.rgb.shape[2]))  # (W, H)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> tuple[Tensor, Tensor]:
        return self.rgb[index], self.labels[index].long()

    def class_pixel_counts(self) -> np.ndarray:
        """Pixels per train id (void excluded), for class weights and reports."""
        counts = torch.bincount(self.labels.flatten().long(), minlength=256)[:NUM_CLASSES]
        return counts.numpy()


def class_weights(pixel_counts: np.ndarray, method: str | None) -> Tensor | None:
    """Cross-entropy class weights from training pixel counts.

    ``log_inverse`` is ENet's 1 / ln(1.02 + p_c): rare classes (traffic lights, poles,
    persons, the ones the attention model promotes) weigh up to ~50 times more than the road.
    Classes absent from training get weight 1 (they have no pixels, so it changes nothing).
    """
    if method in (None, "none"):
        return None
    if method != "log_inverse":
        raise ValueError(f"unknown class weighting {method!r}; use 'none' or 'log_inverse'")
    counts = np.asarray(pixel_counts, dtype=np.float64)
    share = counts / max(counts.sum(), 1.0)
    weights = np.where(counts > 0, 1.0 / np.log(1.02 + share), 1.0)
    return torch.tensor(weights, dtype=torch.float32)


# --------------------------------------------------------------------------- training


def set_batchnorm_momentum(net: nn.Module, momentum: float) -> None:
    """torchvision's MobileNetV3 uses momentum 0.01, made for long ImageNet runs; a short run
    would leave its running statistics near their initial values and ruin eval-mode outputs."""
    for module in net.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.momentum = momentum


def recalibrate_batchnorm(
    net: nn.Module, batches: Iterable[tuple[Tensor, Tensor]], *, device: torch.device | str
) -> int:
    """Re-estimate every BatchNorm's running mean and variance as exact averages over
    ``batches`` with the final weights ("precise BN"), so eval mode matches training.
    Returns the number of batches seen."""
    norms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in norms]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # cumulative average
    was_training = net.training
    net.train()
    seen = 0
    with torch.no_grad():
        for rgb, _labels in batches:
            net(to_float_rgb(rgb.to(device)))
            seen += 1
    for norm, momentum in zip(norms, momenta, strict=True):
        norm.momentum = momentum
    net.train(was_training)
    return seen


def augment_batch(
    rgb: Tensor, labels: Tensor, *, flip_p: float = 0.5, jitter: float = 0.2
) -> tuple[Tensor, Tensor]:
    """Random horizontal flips and brightness / contrast / saturation jitter, per image.

    Flips leave every class a class (a mirrored car is a car); colour jitter stands in for the
    photometric variation between chapters, lighting and real cameras.
    """
    n = rgb.shape[0]
    if flip_p > 0:
        flip = torch.rand(n, device=rgb.device) < flip_p
        rgb = torch.where(flip.view(n, 1, 1, 1), rgb.flip(-1), rgb)
        labels = torch.where(flip.view(n, 1, 1), labels.flip(-1), labels)
    if jitter > 0:
        factors = 1.0 + (torch.rand(3, n, 1, 1, 1, device=rgb.device) * 2 - 1) * jitter
        brightness, contrast, saturation = factors
        rgb = rgb * brightness
        mean = rgb.mean(dim=(1, 2, 3), keepdim=True)
        rgb = (rgb - mean) * contrast + mean
        grey = (rgb * rgb.new_tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
        rgb = (rgb - grey) * saturation + grey
        rgb = rgb.clamp(0.0, 1.0)
    return rgb, labels


def to_float_rgb(rgb: Tensor) -> Tensor:
    """uint8 (N, 3, H, W) -> float in [0, 1]; float input passes through."""
    return rgb.float().div_(255.0) if rgb.dtype == torch.uint8 else rgb


class SegmentationModule(L.LightningModule):
    """Trains a :class:`SegmentationNet` alone: cross-entropy (void ignored), AdamW, one-cycle."""

    def __init__(
        self,
        net: SegmentationNet,
        *,
        lr: float = 2e-3,
        weight_decay: float = 1e-4,
        weights: Tensor | None = None,
        flip_p: float = 0.5,
        jitter: float = 0.2,
        warmup_fraction: float = 0.1,
    ) -> None:
        super().__init__()
        self.net = net
        self.lr = lr
        self.weight_decay = weight_decay
        self.flip_p = flip_p
        self.jitter = jitter
        self.warmup_fraction = warmup_fraction
        self.register_buffer("class_weights", weights, persistent=False)
        self.val_iou = MulticlassJaccardIndex(
            num_classes=net.num_classes, average=None, ignore_index=VOID, validate_args=False
        )
        self.history: list[dict[str, float]] = []
        self._epoch_losses: list[float] = []

    def forward(self, rgb: Tensor) -> Tensor:
        return self.net(rgb)

    def loss(self, logits: Tensor, labels: Tensor) -> Tensor:
        return F.cross_entropy(logits, labels, weight=self.class_weights, ignore_index=VOID)

    def training_step(self, batch: tuple[Tensor, Tensor], batch_idx: int) -> Tensor:
        rgb, labels = batch
        rgb, labels = augment_batch(
            to_float_rgb(rgb), labels, flip_p=self.flip_p, jitter=self.jitter
        )
        loss = self.loss(self.net(rgb), labels)
        self._epoch_losses.append(float(loss.detach()))
        self.log("train/loss", loss, prog_bar=True, batch_size=rgb.shape[0])
        return loss

    def validation_step(self, batch: tuple[Tensor, Tensor], batch_idx: int) -> None:
        rgb, labels = batch
        logits = self.net(to_float_rgb(rgb))
        self.log("val/loss", self.loss(logits, labels), batch_size=rgb.shape[0])
        with native_bincount():
            self.val_iou.update(logits.argmax(1), labels)

    def on_validation_epoch_end(self) -> None:
        present = self.val_iou.confmat.sum(1) > 0
        with native_bincount():
            iou = self.val_iou.compute()
        self.val_iou.reset()
        if present.any() and not self.trainer.sanity_checking:
            self.log("val/mean_iou", iou[present].mean())

    def on_train_epoch_end(self) -> None:
        entry = {"epoch": float(self.current_epoch)}
        if self._epoch_losses:
            entry["train_loss"] = float(np.mean(self._epoch_losses))
        val = self.trainer.callback_metrics.get("val/mean_iou")
        if val is not None:
            entry["val_mean_iou"] = float(val)
        self.history.append(entry)
        self._epoch_losses = []
        log.info("epoch %s", {k: round(v, 4) for k, v in entry.items()})

    def configure_optimizers(self) -> dict[str, Any]:
        optimiser = torch.optim.AdamW(
            self.net.parameters(), lr=self.lr, weight_decay=self.weight_decay
        )
        total = max(1, int(self.trainer.estimated_stepping_batches))
        schedule = torch.optim.lr_scheduler.OneCycleLR(
            optimiser, max_lr=self.lr, total_steps=total, pct_start=self.warmup_fraction
        )
        return {"optimizer": optimiser, "lr_scheduler": {"scheduler": schedule, "interval": "step"}}


# --------------------------------------------------------------------------- evaluation


@contextlib.contextmanager
def native_bincount() -> Iterator[None]:
    """Let torchmetrics count with ``torch.bincount`` even in deterministic mode.

    In deterministic mode torchmetrics swaps bincount for a (pixels x classes^2) comparison:
    1.3 GB and several times slower for a batch of 32 frames at 160x90. Counting integers
    gives the same result in any order, so the native kernel changes nothing.
    """
    enabled = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(False)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(enabled, warn_only=warn_only)


def evaluate_segmentation(
    net: nn.Module,
    frames: Dataset[tuple[Tensor, Tensor]],
    *,
    batch_size: int = 32,
    device: torch.device | str = "cpu",
) -> dict[str, Any]:
    """Per-class IoU (torchmetrics, void ignored) and pixel accuracy on labelled frames.

    A class with no ground-truth pixels in these frames has no IoU (``None``) and is left out
    of ``mean_iou``; a world that never shows a train cannot be scored on trains. Its false
    positives still lower the IoU of the classes they were taken from.
    """
    was_training = net.training
    net.eval()
    # Predictions are argmaxes and labels are cleaned by read_frame: no need to validate them.
    metric = MulticlassJaccardIndex(
        num_classes=NUM_CLASSES, average=None, ignore_index=VOID, validate_args=False
    ).to(device)
    loader = DataLoader(frames, batch_size=batch_size, shuffle=False)
    with torch.no_grad():
        for rgb, labels in loader:
            logits = net(to_float_rgb(rgb.to(device)))
            with native_bincount():
                metric.update(logits.argmax(1), labels.to(device))
    iou = metric.compute().cpu()
    confusion = metric.confmat.cpu().double()
    net.train(was_training)
    gt_pixels = confusion.sum(1)
    present = gt_pixels > 0
    per_class = {
        name: (float(iou[i]) if present[i] else None) for i, name in enumerate(CITYSCAPES_CLASSES)
    }
    total = float(gt_pixels.sum())
    return {
        "mean_iou": float(iou[present].mean()) if present.any() else math.nan,
        "iou_per_class": per_class,
        "pixel_accuracy": float(confusion.diag().sum() / total) if total else math.nan,
        "classes_present": int(present.sum()),
        "frames": len(frames),  # type: ignore[arg-type]
        "pixels_per_class": {n: int(gt_pixels[i]) for i, n in enumerate(CITYSCAPES_CLASSES)},
    }


def routes_under(root: Path | str) -> dict[str, str]:
    """Route name -> map source, for every embedded route under a recordings root."""
    return {path.name: route_map_source(path) for path in list_routes(root)}
