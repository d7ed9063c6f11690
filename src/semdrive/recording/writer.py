"""Writes embedded recordings in the Drive360 layout.

``<root>/<route>/cameraFront/image/<chapter>/imgNNNNN.jpg`` for the camera,
``<root>/<route>/cameraFrontLabel/image/<chapter>/imgNNNNN.png`` for the label
images, ``recording.csv``, ``ground_truth.csv`` and ``route.json`` per route.
A route is written into a temporary folder that is renamed into place only
when it is complete.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
import pandas as pd

from semdrive.io import atomic_dir, write_csv, write_json
from semdrive.recording.schema import (
    CAMERA_FRONT,
    CAMERA_FRONT_LABEL,
    EMBEDDED_RECORDING_COLUMNS,
    GROUND_TRUTH_COLUMNS,
    GROUND_TRUTH_FILE,
    RECORDING_FILE,
    ROUTE_INFO_FILE,
)


def image_path(route: str, sensor: str, chapter: int, frame: int, ext: str) -> str:
    """Drive360 image path relative to the data root."""
    return f"{route}/{sensor}/image/{chapter}/img{frame:05d}.{ext}"


class RouteWriter:
    """Context manager writing one route; nothing appears at ``root/route`` unless it succeeds."""

    def __init__(self, root: Path | str, route: str, *, jpeg_quality: int = 90) -> None:
        self.root = Path(root)
        self.route = route
        self.jpeg_quality = jpeg_quality
        self._atomic = atomic_dir(self.root / route)
        self._tmp: Path | None = None
        self._made_dirs: set[Path] = set()

    def __enter__(self) -> RouteWriter:
        self._tmp = self._atomic.__enter__()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool | None:
        return self._atomic.__exit__(exc_type, exc, tb)

    def _file(self, relative: str) -> Path:
        assert self._tmp is not None, "use RouteWriter as a context manager"
        path = self._tmp / relative.split("/", 1)[1]
        if path.parent not in self._made_dirs:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._made_dirs.add(path.parent)
        return path

    def write_frame(
        self, chapter: int, frame: int, rgb: np.ndarray, labels: np.ndarray
    ) -> tuple[str, str]:
        """Write one camera frame and its label image; return their root-relative paths."""
        camera = image_path(self.route, CAMERA_FRONT, chapter, frame, "jpg")
        label = image_path(self.route, CAMERA_FRONT_LABEL, chapter, frame, "png")
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        jpeg_params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        if not cv2.imwrite(str(self._file(camera)), bgr, jpeg_params):
            raise OSError(f"could not write {camera}")
        if not cv2.imwrite(str(self._file(label)), labels):
            raise OSError(f"could not write {label}")
        return camera, label

    def write_tables(
        self, recording: pd.DataFrame, ground_truth: pd.DataFrame, info: dict[str, Any]
    ) -> None:
        """Write the route's CSVs and its description (call once, last)."""
        assert self._tmp is not None, "use RouteWriter as a context manager"
        write_csv(recording.loc[:, list(EMBEDDED_RECORDING_COLUMNS)], self._tmp / RECORDING_FILE)
        write_csv(ground_truth.loc[:, list(GROUND_TRUTH_COLUMNS)], self._tmp / GROUND_TRUTH_FILE)
        write_json(info, self._tmp / ROUTE_INFO_FILE)
