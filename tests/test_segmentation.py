"""The segmentation network, its frozen wrapper, training stage, metrics and route split.

Every test makes its own data: synthetic street-like frames (sky, buildings, road, vegetation,
a car, a void strip) written in the Drive360 layout with the real RouteWriter.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
from torch import Tensor, nn
from torch.utils.data import TensorDataset
from torchvision.models import mobilenet_v3_large

from semdrive.config import load_config
from semdrive.perception import (
    FrozenSegmentation,
    SegmentationNet,
    evaluate_segmentation,
    load_segmentation,
    split_routes,
    train_segmentation,
)
from semdrive.perception.segmentation import (
    SegmentationFrames,
    augment_batch,
    build_network,
    class_weights,
    read_frame,
    recording_frames,
    save_checkpoint,
)
from semdrive.recording.schema import GROUND_TRUTH_COLUMNS
from semdrive.recording.writer import RouteWriter
from semdrive.sensors import labels as L

WIDTH, HEIGHT = 64, 36
COLOURS = {
    L.SKY: (90, 140, 210),
    L.BUILDING: (150, 115, 95),
    L.ROAD: (105, 105, 105),
    L.VEGETATION: (50, 125, 40),
    L.CAR: (25, 25, 160),
}


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One synthetic frame and its train ids; layout varies per frame."""
    labels = np.full((HEIGHT, WIDTH), L.VEGETATION, np.uint8)
    horizon = int(rng.integers(12, 18))
    labels[:horizon] = L.SKY
    left = int(rng.integers(0, WIDTH // 2))
    labels[int(rng.integers(3, 9)) : horizon, left : left + int(rng.integers(10, 25))] = L.BUILDING
    rows = np.arange(HEIGHT)[:, None] - horizon
    cols = np.abs(np.arange(WIDTH)[None, :] - WIDTH // 2 - rng.integers(-5, 6))
    labels[(rows > 0) & (cols < 4 + rows * 1.4)] = L.ROAD
    car_x, car_y = int(rng.integers(10, WIDTH - 20)), horizon + int(rng.integers(2, 8))
    labels[car_y : car_y + 6, car_x : car_x + 10] = L.CAR
    labels[-3:] = L.VOID  # the bonnet
    rgb = np.zeros((HEIGHT, WIDTH, 3), np.float64)
    for label, colour in COLOURS.items():
        rgb[labels == label] = colour
    rgb += rng.normal(0.0, 8.0, rgb.shape)
    return np.clip(rgb, 0, 255).astype(np.uint8), labels


def _write_route(root: Path, route: str, frames: int = 24, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    recording, truth = [], []
    with RouteWriter(root, route) as writer:
        for i in range(frames):
            chapter, frame = i // 12, i % 12
            camera, label = writer.write_frame(chapter, frame, *_scene(rng))
            base = {"time": i / 10, "chapter": chapter, "frame": frame}
            sensors = dict(gpsLatitude=60.1, gpsLongitude=24.9, gpsPrecision=3.0, canSpeed=30.0)
            recording.append(
                base
                | sensors
                | {"cameraFront": camera, "cameraFrontLabel": label, "canSteering": 0}
            )
            truth.append(base | {c: 0 for c in GROUND_TRUTH_COLUMNS if c not in base})
        writer.write_tables(pd.DataFrame(recording), pd.DataFrame(truth), {"route": route})


@pytest.fixture(autouse=True, scope="module")
def one_thread() -> Iterator[None]:
    """One torch thread: on a busy CI machine two OpenMP threads can be ten times slower."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("recordings")
    for seed, route in enumerate(("city_00", "city_01", "country_00")):
        _write_route(root, route, seed=seed)
    return root


TRAIN = dict(
    epochs=8, batch_size=8, lr=3e-3, weight_decay=1e-4, warmup_fraction=0.1, class_weights="none",
    flip_p=0.5, colour_jitter=0.1, bn_momentum=0.1, precise_bn_batches=4, validate=False,
    accelerator="cpu", deterministic=True, num_threads=1,
)  # fmt: skip


def _config(recordings: Path, out_dir: Path, **train: object) -> dict:
    return {
        "recordings": str(recordings),
        "out_dir": str(out_dir),
        "seed": 0,
        "model": {"arch": "lraspp_mobilenet_v3_large"},
        "split": {"val_routes": None, "test_routes": None},
        "data": {"image_width": WIDTH, "image_height": HEIGHT, "frame_stride": 1},
        "train": TRAIN | train,
        "eval": {"batch_size": 16},
    }


@pytest.mark.parametrize(
    ("arch", "size"),
    [
        ("lraspp_mobilenet_v3_large", (160, 90)),
        ("lraspp_mobilenet_v3_large", (75, 41)),
        ("lraspp_mobilenet_v3_large", (320, 180)),
        ("deeplabv3_mobilenet_v3_large", (160, 90)),
    ],
)
def test_masks_have_the_input_size_and_sum_to_one(arch: str, size: tuple[int, int]) -> None:
    width, height = size
    frozen = load_segmentation(None, arch=arch)
    rgb = torch.rand(2, 3, height, width)
    logits = frozen(rgb)
    assert logits.shape == (2, L.NUM_CLASSES, height, width)
    masks = frozen.confidence_masks(rgb)
    assert masks.shape == logits.shape and (masks >= 0).all()
    assert torch.allclose(masks.sum(1), torch.ones(2, height, width), atol=1e-5)
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        frozen(torch.rand(2, 4, height, width))


class _TinyDriver(nn.Module):
    """A driving-model stand-in: RGB + 19 masks (22 channels) -> one number."""

    def __init__(self, segmentation: FrozenSegmentation) -> None:
        super().__init__()
        self.segmentation = segmentation
        self.attention = nn.Parameter(torch.ones(L.NUM_CLASSES))
        self.head = nn.Sequential(nn.Conv2d(22, 4, 3), nn.BatchNorm2d(4), nn.AdaptiveAvgPool2d(1))

    def forward(self, rgb: Tensor) -> Tensor:
        masks = self.segmentation.confidence_masks(rgb) * self.attention.view(1, -1, 1, 1)
        return self.head(torch.cat([rgb, masks], 1)).sum()


def test_frozen_network_is_untouched_by_a_driving_model_optimiser_step() -> None:
    frozen = load_segmentation(None)
    assert not [p for p in frozen.parameters() if p.requires_grad]
    before = {k: v.clone() for k, v in frozen.state_dict().items()}  # BatchNorm stats included
    driver = _TinyDriver(frozen)
    driver.train()
    assert not frozen.training and not frozen.net.training
    optimiser = torch.optim.Adam(driver.parameters(), lr=0.1)
    driver(torch.rand(4, 3, 45, 80)).backward()
    assert driver.attention.grad is not None and driver.attention.grad.abs().sum() > 0
    optimiser.step()
    after = frozen.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_training_on_synthetic_recordings_lowers_the_loss_and_writes_the_stage(
    recordings: Path, tmp_path: Path
) -> None:
    cfg = _config(recordings, tmp_path / "seg", validate=True)
    cfg["split"] = {"val_routes": ["country_00"], "test_routes": ["city_01"]}
    metrics = train_segmentation(cfg)
    losses = [entry["train_loss"] for entry in metrics["history"]]
    assert len(losses) == 8 and losses[-1] < 0.5 * losses[0]
    assert "val_mean_iou" in metrics["history"][-1]
    assert metrics["val"]["frames"] == 24 and metrics["val"]["classes_present"] == len(COLOURS)
    assert metrics["split"] == {"train": ["city_00"], "val": ["country_00"], "test": ["city_01"]}
    written = json.loads((tmp_path / "seg" / "metrics.json").read_text())
    assert written["test"]["mean_iou"] == pytest.approx(metrics["test"]["mean_iou"])
    test = metrics["test"]
    assert test["frames"] == 24 and test["classes_present"] == len(COLOURS)
    assert test["iou_per_class"]["person"] is None  # no person pixels: no IoU, not a zero
    assert test["mean_iou"] > 0.5, test["iou_per_class"]  # flat colours are easy
    assert metrics["train_time_s"] > 0 and metrics["image_width"] == WIDTH
    # the checkpoint is what the driving models load, and it reproduces the stage's scores
    frozen = load_segmentation(tmp_path / "seg" / "model.pt")
    assert frozen.image_size == (WIDTH, HEIGHT)
    held_out = SegmentationFrames(recording_frames(recordings, ["city_01"]), (WIDTH, HEIGHT))
    again = evaluate_segmentation(frozen, held_out)
    assert again["mean_iou"] == pytest.approx(test["mean_iou"], abs=1e-6)
    assert not list(tmp_path.joinpath("seg").glob(".*tmp"))  # nothing half-written is left


def test_training_is_deterministic_for_a_seed(recordings: Path, tmp_path: Path) -> None:
    states = []
    for run in ("a", "b"):
        train_segmentation(_config(recordings, tmp_path / run, epochs=2))
        states.append(torch.load(tmp_path / run / "model.pt", weights_only=True)["state_dict"])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


@pytest.mark.parametrize("size", ["tiny", "embedded", "paper"])
def test_the_stage_config_composes_and_trains(size: str, recordings: Path, tmp_path: Path) -> None:
    overrides = [
        f"segmentation_size={size}",
        f"recordings={recordings}",
        f"out_dir={tmp_path}",
        "split.val_routes=[country_00]",
        "split.test_routes=[city_01]",
        f"data.image_width={WIDTH}",
        f"data.image_height={HEIGHT}",
        "train.epochs=1",
        "train.num_threads=1",
        "train.accelerator=cpu",
        "train.precision=32-true",
        "train.num_workers=0",
    ]
    cfg = load_config("segmentation", ["world=tiny", *overrides])
    metrics = train_segmentation(cfg)
    assert metrics["epochs"] == 1 and metrics["split"]["train"] == ["city_00"]
    assert (tmp_path / "model.pt").is_file() and (tmp_path / "metrics.json").is_file()


def test_frames_are_resized_and_unknown_ids_become_void(recordings: Path) -> None:
    refs = recording_frames(recordings, ["city_00"], frame_stride=12)
    frames = SegmentationFrames(refs, (32, 18))
    rgb, labels = frames[0]
    assert rgb.shape == (3, 18, 32) and rgb.dtype == torch.uint8 and labels.shape == (18, 32)
    assert set(labels.unique().tolist()) <= {*COLOURS, L.VOID}
    counts = frames.class_pixel_counts()
    assert counts.shape == (L.NUM_CLASSES,) and counts[L.ROAD] > 0 and counts[L.PERSON] == 0
    assert read_frame(refs[0])[1].shape == (HEIGHT, WIDTH)
    odd = refs[0].label.parent / "odd.png"
    cv2.imwrite(str(odd), np.full((HEIGHT, WIDTH), 40, np.uint8))
    assert (read_frame(replace(refs[0], label=odd))[1] == L.VOID).all()


class _ClassFromRed(nn.Module):
    """A net with a known output: the red channel of the input holds the predicted train id."""

    def forward(self, rgb: Tensor) -> Tensor:
        predicted = (rgb[:, 0] * 255).round().long()
        return nn.functional.one_hot(predicted, L.NUM_CLASSES).permute(0, 3, 1, 2).float()


def test_iou_is_per_class_and_ignores_void() -> None:
    target = torch.tensor([[0, 0, 0, 0], [1, 1, 1, 1], [255, 255, 2, 2], [0, 0, 1, 1]])
    predicted = torch.tensor([[0, 0, 0, 1], [1, 1, 1, 1], [5, 5, 2, 3], [0, 0, 1, 1]])
    rgb = torch.zeros(1, 3, 4, 4, dtype=torch.uint8)
    rgb[0, 0] = predicted.to(torch.uint8)
    scores = evaluate_segmentation(_ClassFromRed(), TensorDataset(rgb, target[None]))
    iou = scores["iou_per_class"]
    assert iou["road"] == pytest.approx(5 / 6)
    assert iou["sidewalk"] == pytest.approx(6 / 7)
    assert iou["building"] == pytest.approx(1 / 2)  # its pixel predicted as wall counts against it
    assert iou["wall"] is None and iou["pole"] is None  # pole predicted only on void pixels
    assert scores["mean_iou"] == pytest.approx((5 / 6 + 6 / 7 + 1 / 2) / 3)
    assert scores["pixel_accuracy"] == pytest.approx(12 / 14)
    assert scores["pixels_per_class"]["road"] == 6


def test_checkpoint_round_trip_gives_the_same_outputs(tmp_path: Path) -> None:
    torch.manual_seed(3)
    net = build_network("lraspp_mobilenet_v3_large")
    net.eval()
    rgb = torch.rand(2, 3, 90, 160)
    expected = net(rgb)
    save_checkpoint(net, tmp_path / "model.pt", image_size=(160, 90))
    assert torch.equal(load_segmentation(tmp_path / "model.pt")(rgb), expected)
    # a plain torchvision state dict (e.g. Cityscapes-trained), saved from a DataParallel wrapper
    torch.save({f"module.{k}": v for k, v in net.model.state_dict().items()}, tmp_path / "cs.pth")
    assert torch.equal(load_segmentation(tmp_path / "cs.pth")(rgb), expected)
    with pytest.raises(ValueError, match="does not fit"):
        load_segmentation(tmp_path / "cs.pth", arch="deeplabv3_mobilenet_v3_large")
    with pytest.raises(ValueError, match="holds a lraspp"):
        load_segmentation(tmp_path / "model.pt", arch="deeplabv3_mobilenet_v3_large")


def test_stage_imports_a_local_state_dict_for_real_data(tmp_path: Path) -> None:
    """Real data has no label images: the stage only converts a Cityscapes-trained file."""
    torch.manual_seed(4)
    net = build_network("deeplabv3_mobilenet_v3_large").eval()
    torch.save({"state_dict": net.model.state_dict()}, tmp_path / "cityscapes.pth")
    cfg = _config(tmp_path, tmp_path / "seg", epochs=0)
    cfg["recordings"] = None
    cfg["model"] = {"arch": net.arch, "init_weights": str(tmp_path / "cityscapes.pth")}
    metrics = train_segmentation(cfg)
    assert "test" not in metrics and metrics["epochs"] == 0
    rgb = torch.rand(1, 3, 90, 160)
    assert torch.equal(load_segmentation(tmp_path / "seg" / "model.pt")(rgb), net(rgb))


def test_imagenet_backbone_weights_load_from_a_local_file(tmp_path: Path) -> None:
    classifier = mobilenet_v3_large(weights=None)
    torch.save(classifier.state_dict(), tmp_path / "mobilenet_v3_large.pth")
    net = build_network(pretrained_backbone=tmp_path / "mobilenet_v3_large.pth")
    first = net.model.backbone.state_dict()["0.0.weight"]
    assert torch.equal(first, classifier.features[0][0].weight)


def test_split_is_by_route_and_no_route_is_in_two_splits(recordings: Path) -> None:
    routes = [f"{m}_{i:02d}" for m in ("helsinki", "countryside") for i in range(4)]
    split = split_routes(routes)
    assert split.test == ("countryside_03", "helsinki_03")
    assert split.val == ("countryside_02", "helsinki_02")
    parts = [set(split.train), set(split.val), set(split.test)]
    assert set().union(*parts) == set(routes) and sum(map(len, parts)) == len(routes)
    assert split_routes(["a_00", "b_00"]).test == ("b_00",)  # one route per map: last overall
    named = split_routes(routes, val_routes=[], test_routes=["helsinki_00"])
    assert named.test == ("helsinki_00",) and named.val == () and len(named.train) == 7
    with pytest.raises(ValueError, match="both"):
        split_routes(routes, val_routes=["helsinki_00"], test_routes=["helsinki_00"])
    with pytest.raises(ValueError, match="not among"):
        split_routes(routes, test_routes=["nowhere_00"])
    with pytest.raises(ValueError, match="no route left"):
        split_routes(["a_00"], test_routes=["a_00"])
    # the frames of a split come from its routes only
    split = split_routes(["city_00", "city_01", "country_00"])
    assert split.test == ("city_01",)
    for routes_of_split in (split.train, split.test):
        frames = recording_frames(recordings, routes_of_split, frame_stride=5)
        assert {f.route for f in frames} == set(routes_of_split)
    assert len(recording_frames(recordings, ["city_00"], frame_stride=5)) == 5  # 0, 5, ... 20 of 24


def test_augmentation_flips_images_and_labels_together() -> None:
    torch.manual_seed(0)
    rgb = torch.rand(8, 3, 6, 10)
    labels = torch.arange(10).repeat(8, 6, 1)
    rgb_out, labels_out = augment_batch(rgb, labels, flip_p=0.5, jitter=0.0)
    flipped = labels_out[:, 0, 0] == 9
    assert 0 < int(flipped.sum()) < 8
    assert torch.equal(rgb_out[flipped], rgb[flipped].flip(-1))
    assert torch.equal(rgb_out[~flipped], rgb[~flipped])
    jittered, _ = augment_batch(rgb, labels, flip_p=0.0, jitter=0.3)
    assert jittered.min() >= 0 and jittered.max() <= 1 and not torch.equal(jittered, rgb)


def test_class_weights_favour_rare_classes() -> None:
    counts = np.zeros(L.NUM_CLASSES)
    counts[L.ROAD], counts[L.TRAFFIC_LIGHT] = 10_000, 10
    weights = class_weights(counts, "log_inverse")
    assert weights is not None and weights[L.TRAFFIC_LIGHT] > 10 * weights[L.ROAD]
    assert weights[L.TRAIN] == 1.0 and class_weights(counts, "none") is None


def test_network_alone_is_a_plain_module() -> None:
    net = SegmentationNet()
    assert sum(p.numel() for p in net.parameters() if p.requires_grad) > 1_000_000
    assert "mean" not in net.state_dict()  # the normalisation is not a weight
