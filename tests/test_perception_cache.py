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
