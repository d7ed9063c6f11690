"""A contact sheet of camera frames beside their label images, so a reader sees what the model sees.

Frames are picked from the ground truth to show the situations the paper is
about: approaching a red and a green traffic light, a pedestrian crossing,
a winding countryside road, a turn at a junction, and following a vehicle.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from semdrive.io import atomic_path
from semdrive.recording.reader import read_recordings
from semdrive.sensors.labels import colorize

CELL_SCALE = 3


def _pick_frames(table: pd.DataFrame, rows: int, seed: int) -> list[tuple[str, pd.Series]]:
    """(caption, row) pairs, one per situation that the data has."""
    rng = np.random.default_rng(seed)
    moving = table["canSpeed"] > 5
    city = table["route"].str.startswith("helsinki")
    light_near = table.distance_to_traffic_light_m.lt(40)
    situations = [
        ("red light ahead", table.traffic_light_state.eq("r") & light_near),
        ("green light ahead", table.traffic_light_state.eq("g") & light_near & moving),
        ("crossing ahead", table.distance_to_crossing_m.lt(25) & city),
        ("turning at a junction", table.canSteering.abs().gt(150) & moving),
        ("city street", city & moving),
        ("winding road", table.curvature_1pm.abs().gt(0.01) & table.speed_limit_kmh.eq(80)),
        ("countryside", ~city & moving),
        ("village", ~city & table.speed_limit_kmh.le(50) & moving),
    ]  # fmt: skip
    picked = []
    for caption, mask in situations:
        candidates = table.index[mask & table.image_ok]
        if len(candidates):
            picked.append((caption, table.loc[rng.choice(candidates)]))
    while len(picked) < rows and len(table):
        picked.append(("random", table.loc[rng.choice(table.index)]))
    return picked[:rows]


def _light_note(row: pd.Series) -> str:
    distance = row.distance_to_traffic_light_m
    if pd.isna(distance):
        return "no traffic light within 250 m"
    return f"light {row.traffic_light_state} in {distance:.0f} m"


def make_contact_sheet(
    recordings_root: Path | str, out_png: Path | str, *, rows: int = 8, seed: int = 0
) -> Path:
    """Write a PNG with ``rows`` lines of [camera | label image | caption]."""
    root = Path(recordings_root)
    table, _ = read_recordings(root, with_ground_truth=True)
    lines = []
    for caption, row in _pick_frames(table, rows, seed):
        rgb = cv2.cvtColor(cv2.imread(str(root / row.cameraFront)), cv2.COLOR_BGR2RGB)
        labels = cv2.imread(str(root / row.cameraFrontLabel), cv2.IMREAD_UNCHANGED)
        h, w = rgb.shape[:2]
        size = (w * CELL_SCALE, h * CELL_SCALE)
        cells = [
            cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)
            for img in (rgb, colorize(labels))
        ]
        text = np.full((size[1], 300, 3), 255, np.uint8)
        notes = [
            caption,
            f"{row.route} ch{row.chapter} #{row.frame}",
            f"speed {row.canSpeed:.0f} km/h, limit {row.speed_limit_kmh:.0f}",
            f"steering {row.canSteering:+.0f} deg",
            _light_note(row),
        ]
        for k, note in enumerate(notes):
            cv2.putText(
                text,
                note,
                (8, 28 + 30 * k),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.6,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
        lines.append(np.hstack([cells[0], np.full((size[1], 6, 3), 255, np.uint8), cells[1], text]))
    sheet = np.vstack(
        [np.pad(line, ((3, 3), (0, 0), (0, 0)), constant_values=255) for line in lines]
    )
    out_png = Path(out_png)
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {out_png}")
    with atomic_path(out_png) as tmp:
        tmp.write_bytes(encoded.tobytes())
    return out_png
