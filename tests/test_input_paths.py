"""One input path: the batch a model reads in closed loop is the batch it was trained on.

Training reads camera frames that the world rendered and wrote (``RouteWriter``), that the
perception stage cached (``cache_route``) and that the DataModule's decoder stacks
(``SampleDecoder.from_cache``). The closed loop renders the same frames itself and feeds them
through ``CameraView`` (JPEG round trip, segmentation, flow) and ``ModelDriver`` (the K-step
history). Rendered from the same poses, road users, signals, lighting and noise seed, the
two must give the same camera inputs, oracle masks included.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from semdrive.dataset.datamodule import SampleDecoder, images_to_float
from semdrive.driving.camera_view import CameraView
from semdrive.driving.drivers import ModelDriver
from semdrive.experiment import build_driving_model, compose_experiment
from semdrive.io import write_json
from semdrive.perception.cache import CACHE_FILE, CacheSpec, PerceptionCache, cache_route
from semdrive.perception.segmentation import SegmentationNet, load_segmentation, save_checkpoint
from semdrive.recording.schema import CAMERA_FRONT, CAMERA_FRONT_LABEL
from semdrive.recording.writer import RouteWriter
from semdrive.sensors.camera import CameraRenderer, sample_photometric
from test_camera import _car_ahead, _pose, world  # noqa: F401  (the module's scene fixture)

HISTORY, STRIDE = 3, 3  # K steps, 3 frames apart: frames 0, 3, 6 make the sample at frame 6
FRAMES = (HISTORY - 1) * STRIDE + 1
CAMERA_KEYS = ("camera_features", "flow", "masks")


@pytest.mark.parametrize(
    ("experiment", "masks_from"), [("segmask", "network"), ("attention_oracle", "labels")]
)
def test_a_drive_gives_the_same_camera_batch_through_the_cache_and_the_driver(
    world: dict,  # noqa: F811
    tmp_path: Path,
    experiment: str,
    masks_from: str,
) -> None:
    torch.manual_seed(0)
    save_checkpoint(SegmentationNet(), tmp_path / "model.pt", image_size=(160, 90))
    segmentation = load_segmentation(tmp_path / "model.pt")
    spec = CacheSpec(image_size=(160, 90), mask_size=(32, 18), batch_size=4)
    renderer = CameraRenderer(world["scene"])
    photometric = sample_photometric(np.random.default_rng(3), 0.3)
    states = {world["tl"]: "r" * 20}
    poses = [_pose(world, 40.0 - 1.0 * i) for i in range(FRAMES)]  # 10 m/s at 10 Hz
    agents = [[_car_ahead(pose, 15.0 - 0.5 * i)] for i, pose in enumerate(poses)]

    # training's path: rendered, written, cached, decoded
    rng = np.random.default_rng(11)
    recordings = tmp_path / "recordings"
    with RouteWriter(recordings, "drive_00", jpeg_quality=90) as writer:
        written = [
            writer.write_frame(
                0, i, *renderer.render(*pose, a, states, photometric=photometric, rng=rng)
            )
            for i, (pose, a) in enumerate(zip(poses, agents, strict=True))
        ]
    rows = pd.DataFrame(
        {
            "chapter": 0,
            "frame": range(FRAMES),
            CAMERA_FRONT: [camera for camera, _ in written],
            CAMERA_FRONT_LABEL: [label for _, label in written],
        }
    )
    counts = cache_route(rows, recordings, segmentation, spec, tmp_path / "cache" / "drive_00")
    assert counts == {"frames": FRAMES, "skipped": 0, "labels_missing": 0}
    write_json(  # the stage's summary: the decoder reads the arrays, this gives their shapes
        {"spec": {"feature_grid": [4, 2], "mask_size": [32, 18], "frame_step": 1},
         "feature_channels": 0},
        tmp_path / "cache" / CACHE_FILE,
    )  # fmt: skip
    decoder = SampleDecoder(
        {"steering_deg": {"mean": 0.0, "std": 1.0}, "speed_kmh": {"mean": 0.0, "std": 1.0}},
        HISTORY,
        camera=False,
        renders=(),
        cache=PerceptionCache(tmp_path / "cache"),
        cached=CAMERA_KEYS,
        stride=STRIDE,
        masks_from=masks_from,
    )
    trained = images_to_float(decoder.from_cache({"route": "drive_00", "chapter": 0,
                                                  "frame": FRAMES - 1}))  # fmt: skip

    # the closed loop's path: every frame rendered, every STRIDE-th perceived and pushed
    net = build_driving_model(compose_experiment(experiment, size="tiny"))
    driver = ModelDriver(net, HISTORY, spacing=1, name=experiment, masks_from=masks_from)
    assert set(CAMERA_KEYS) <= set(driver.camera_keys)
    view = CameraView(
        renderer,
        photometric,
        np.random.default_rng(11),
        keys=driver.camera_keys,
        segmentation=segmentation,
        spec=spec,
        jpeg_quality=90,
        masks_from=driver.masks_from,
    )
    route_inputs = {key: np.zeros((1,), np.float32) for key in driver.route_keys}
    for i, (pose, a) in enumerate(zip(poses, agents, strict=True)):
        frame = view.observe(*pose, a, states, perceive=i % STRIDE == 0)
        if i % STRIDE == 0:
            driver.push({**frame.inputs, **route_inputs})
    assert driver.ready
    driven = driver.batch()

    for key in CAMERA_KEYS:
        assert driven[key].shape == (1, *trained[key].shape), key
        assert driven[key].dtype == trained[key].dtype, key
    # flow and the oracle's masks come from the same pixels: equal bit for bit
    torch.testing.assert_close(driven["flow"][0], trained["flow"], rtol=0, atol=0)
    assert driven["flow"][0, 1:].abs().sum() > 0  # the car moved: the flow is not empty
    # the network sees one frame in closed loop and a batch of them in the stage: float noise
    # of the batched convolutions, then the same float16 / uint8 rounding on both sides
    torch.testing.assert_close(
        driven["camera_features"][0], trained["camera_features"], rtol=1e-2, atol=1e-3
    )
    if masks_from == "labels":
        torch.testing.assert_close(driven["masks"][0], trained["masks"], rtol=0, atol=0)
    else:
        assert (driven["masks"][0] - trained["masks"]).abs().max() <= 1.5 / 255
