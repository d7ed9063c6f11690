"""The perception stage's per-frame cache: what it writes, how the DataModule reads it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from semdrive.perception.cache import (
    CacheSpec,
    FlowEstimator,
    PerceptionCache,
    backbone_and_masks,
    label_masks,
    perception_stage,
)
from semdrive.perception.segmentation import SegmentationNet, load_segmentation, save_checkpoint
from test_segmentation import _write_route


@pytest.fixture(scope="module")
def cached(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("cache")
    recordings = root / "recordings"
    _write_route(recordings, "city_00", frames=24, seed=0)
    # one unreadable frame: a counted skip, not a crash
    broken = sorted((recordings / "city_00").rglob("*.jpg"))[4]
    broken.write_bytes(b"not a jpeg")
    torch.manual_seed(0)
    save_checkpoint(SegmentationNet(), root / "model.pt", image_size=(64, 36))
    cfg = {
        "recordings": str(recordings), "segmentation_checkpoint": str(root / "model.pt"),
        "out_dir": str(root / "perception"), "routes": None, "image_size": [64, 36],
        "feature_grid": [4, 2], "mask_size": [16, 9], "frame_step": 2, "batch_size": 5,
        "num_threads": 1,
    }  # fmt: skip
    return root, perception_stage(cfg)


def test_every_cached_frame_has_features_masks_and_flow(cached: tuple[Path, dict]) -> None:
    root, info = cached
    folder = root / "perception" / "city_00"
    frames = np.load(folder / "frames.npy")
    # 2 chapters x 12 frames, every 2nd frame, one of them unreadable
    assert info["frames"] == len(frames) == 11 and info["skipped"] == 1
    assert (frames[:, 1] % 2 == 0).all()
    features, masks = np.load(folder / "features.npy"), np.load(folder / "masks.npy")
    flow = np.load(folder / "flow.npy")
    assert features.shape == (11, 960, 2, 4) and features.dtype == np.float16
    assert masks.shape == (11, 19, 9, 16) and masks.dtype == np.uint8
    assert flow.shape == (11, 2, 9, 16)
    # confidences x 255: each pixel's classes sum to about 255 (rounding per class)
    assert np.abs(masks.astype(int).sum(axis=1) - 255).max() <= 19
    first_of_chapter = frames[:, 1] == 0
    assert (flow[first_of_chapter] == 0).all()  # no previous frame in the chapter


def test_cache_matches_the_online_network(cached: tuple[Path, dict]) -> None:
    root, _ = cached
    segmentation = load_segmentation(root / "model.pt")
    rgb = torch.rand(2, 3, 36, 64)
    spec = CacheSpec(image_size=(64, 36), mask_size=(64, 36))
    _, masks = backbone_and_masks(segmentation, rgb, spec)
    # at the frame's size the cached masks are the frozen network's own confidence masks
    torch.testing.assert_close(masks, segmentation.confidence_masks(rgb), atol=1e-5, rtol=1e-4)


def test_flow_sees_a_shifted_image() -> None:
    rng = np.random.default_rng(0)
    base = (rng.random((36, 80)) * 255).astype(np.uint8)
    base = np.kron(base, np.ones((3, 3), np.uint8))[:90, :160].copy()  # smooth-ish texture
    shifted = np.roll(base, 4, axis=1)
    flow = FlowEstimator((16, 9))(base, shifted).astype(np.float32)
    # 4 px right in 0.1 s on a 160 px frame: 0.25 frame widths per second
    assert np.median(flow[0, 2:-2, 2:-2]) == pytest.approx(0.25, abs=0.06)
    assert abs(np.median(flow[1])) < 0.05


def test_reading_a_history_and_a_missing_frame(cached: tuple[Path, dict]) -> None:
    root, _ = cached
    cache = PerceptionCache(root / "perception")
    assert cache.frame_step == 2 and cache.mask_shape == (9, 16)
    arrays = cache.read("city_00", 1, [2, 4, 6], ["masks", "flow"])
    assert arrays["masks"].shape == (3, 19, 9, 16) and arrays["flow"].shape == (3, 2, 9, 16)
    with pytest.raises(KeyError, match="not in the cache"):
        cache.read("city_00", 0, [3], ["masks"])  # odd frames are not cached
    # the unreadable frame (chapter 0, frame 4) is missing: the DataModule skips its samples
    assert cache.has({"route": "city_00", "chapter": 0}, [0, 2])
    assert not cache.has({"route": "city_00", "chapter": 0}, [2, 4])
    assert not cache.has({"route": "nowhere_00", "chapter": 0}, [0])
    with pytest.raises(KeyError, match="not in the perception cache"):
        cache.read("nowhere_00", 0, [0], ["masks"])
    with pytest.raises(FileNotFoundError, match="perception stage"):
        PerceptionCache(root / "missing")


def test_label_masks_are_the_class_shares_of_each_cell() -> None:
    label = np.zeros((4, 8), np.uint8)  # 2 x 2 cells of 2 x 4 pixels at mask size (2, 2)
    label[:, 4:] = 13  # the right half is car
    label[0, :2] = 255  # void pixels count for no class
    label[3, 6:] = 6  # a quarter of the bottom-right cell is traffic light
    masks = label_masks(label, 19, (2, 2))
    assert masks.shape == (19, 2, 2) and masks.dtype == np.uint8
    assert masks[0, 0, 0] == round(255 * 6 / 8) and masks[0, 1, 0] == 255  # road, left
    assert masks[13, 0, 1] == 255 and masks[13, 1, 1] == round(255 * 6 / 8)
    assert masks[6, 1, 1] == round(255 * 2 / 8)
    assert masks[:, 0, 0].sum() == round(255 * 6 / 8)  # the void quarter is in no class


def test_the_cache_holds_the_oracle_masks_of_the_label_images(cached: tuple[Path, dict]) -> None:
    root, info = cached
    cache = PerceptionCache(root / "perception")
    oracle = np.load(root / "perception" / "city_00" / "label_masks.npy")
    assert oracle.shape == (11, 19, 9, 16) and oracle.dtype == np.uint8
    assert info["routes"]["city_00"]["labels_missing"] == 0
    shares = oracle.astype(int).sum(axis=1)  # (11, 9, 16): the pixels with a class, x 255
    assert np.abs(shares[:, :-1] - 255).max() <= 19  # every pixel has a class ...
    assert np.abs(shares[:, -1] - 64).max() <= 19  # ... but the void bonnet's 3 of 4 rows
    arrays = cache.read("city_00", 0, [0, 2], ["label_masks", "masks"])
    assert arrays["label_masks"].shape == arrays["masks"].shape == (2, 19, 9, 16)


def test_the_decoder_reads_the_oracle_masks_as_the_masks_key(cached: tuple[Path, dict]) -> None:
    from semdrive.dataset.datamodule import SampleDecoder

    root, _ = cached
    cache = PerceptionCache(root / "perception")
    norm = {"steering_deg": {"mean": 0.0, "std": 1.0}, "speed_kmh": {"mean": 0.0, "std": 1.0}}
    meta = {"route": "city_00", "chapter": 0, "frame": 8}
    decoders = {
        source: SampleDecoder(norm, 2, cache=cache, cached=("masks",), stride=2, masks_from=source)
        for source in ("network", "labels")
    }
    expected = cache.read("city_00", 0, [6, 8], ["masks", "label_masks"])
    np.testing.assert_array_equal(decoders["network"].from_cache(meta)["masks"], expected["masks"])
    np.testing.assert_array_equal(
        decoders["labels"].from_cache(meta)["masks"], expected["label_masks"]
    )
    with pytest.raises(ValueError, match="masks_from must be one of"):
        SampleDecoder(norm, 2, cache=cache, cached=("masks",), masks_from="oracle")
