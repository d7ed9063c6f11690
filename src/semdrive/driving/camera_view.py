"""What a driver sees: the front camera rendered from the ego's pose, and the frozen
perception computed from it exactly as the perception stage computed it from the recordings.

Per step: the camera renders the scene (the chapter's lighting, seeded sensor noise), the frame
goes through the recording's JPEG round trip (the models were trained on decoded JPEGs), and —
on the steps the model reads — the segmentation network gives the pooled backbone features and
the confidence masks (or, for a model trained on the oracle's masks, the label image's class
shares: ``masks_from="labels"``), and OpenCV's DIS flow is taken from the previous step's
frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from semdrive.perception.cache import CacheSpec, FlowEstimator, backbone_and_masks, label_masks
from semdrive.perception.segmentation import FrozenSegmentation
from semdrive.sensors.camera import CameraRenderer
from semdrive.world.state import AgentState

#: Batch keys that need the segmentation network (the rest: camera pixels, flow).
NETWORK_KEYS = ("camera_features", "masks")


@dataclass
class CameraFrame:
    """One step's camera image and, where computed, its perception (batch layouts)."""

    rgb: np.ndarray  # (H, W, 3) uint8, after the JPEG round trip
    inputs: dict[str, np.ndarray]


class CameraView:
    """The ego's front camera and its frozen perception, step by step."""

    def __init__(
        self,
        renderer: CameraRenderer,
        photometric: Mapping[str, float],
        rng: np.random.Generator,
        *,
        keys: Sequence[str],
        segmentation: FrozenSegmentation | None,
        spec: CacheSpec,
        jpeg_quality: int = 90,
        rate_hz: float = 10.0,
        masks_from: str = "network",
    ) -> None:
        self.renderer = renderer
        self.masks_from = masks_from
        self.photometric = dict(photometric)
        self.rng = rng
        self.keys = tuple(keys)
        if any(k in NETWORK_KEYS for k in self.keys) and segmentation is None:
            raise ValueError(f"the inputs {list(self.keys)} need the segmentation network")
        self.segmentation = segmentation
        self.spec = spec
        self.jpeg = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        self.flow = FlowEstimator(spec.mask_size, rate_hz)
        self.previous_grey: np.ndarray | None = None

    def reset_motion(self) -> None:
        """Forget the previous frame (the flow of the next frame is zero, as on a chapter's
        first frame): after the ego was put somewhere else."""
        self.previous_grey = None

    def observe(
        self,
        x_m: float,
        y_m: float,
        heading_rad: float,
        agents: Sequence[AgentState],
        signal_states: Mapping[str, str],
        perceive: bool,
    ) -> CameraFrame:
        """Render the frame at the ego's pose; with ``perceive`` also the model's inputs."""
        rgb, label = self.renderer.render(
            x_m, y_m, heading_rad, agents, signal_states, photometric=self.photometric,
            rng=self.rng,
        )  # fmt: skip
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), self.jpeg)
        if not ok:
            raise RuntimeError("JPEG encoding of a camera frame failed")
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
        size = tuple(self.spec.image_size)
        if (bgr.shape[1], bgr.shape[0]) != size:
            bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        inputs: dict[str, np.ndarray] = {}
        if perceive:
            if "flow" in self.keys:
                inputs["flow"] = self.flow(self.previous_grey, grey).astype(np.float32)
            if "camera" in self.keys:
                inputs["camera"] = np.ascontiguousarray(rgb.transpose(2, 0, 1))
            if any(k in NETWORK_KEYS for k in self.keys):
                tensor = torch.from_numpy(rgb).permute(2, 0, 1)[None].float().div_(255.0)
                with torch.inference_mode():  # no autograd bookkeeping: ~1.5x faster here
                    pooled, confidence = backbone_and_masks(self.segmentation, tensor, self.spec)
                # the cache stores float16 features and uint8 masks: round the same way
                inputs["camera_features"] = pooled[0].half().float().numpy()
                inputs["masks"] = (confidence[0] * 255.0).round_().to(torch.uint8).numpy()
            if "masks" in self.keys and self.masks_from == "labels":
                inputs["masks"] = label_masks(
                    label, int(inputs["masks"].shape[0]), self.spec.mask_size
                )
        self.previous_grey = grey
        return CameraFrame(rgb, inputs)
