"""Sequence samples: which rows make a sample, and what a sample holds.

One sample per 10 Hz row t of an annotated recording that has K history
observations (frames t - (K-1)*stride ... t) and a 3 s future inside the same
chapter: the human's (steering, speed) at t+1, t+2, t+3 s are its targets.
A sample never crosses a chapter boundary, and rows whose frames are missing
(gaps in the frame numbers), whose image is flagged bad, or whose targets are
NaN are skipped and counted.

The same code assembles a sample from the raw Drive360 layout (JPEG folders +
CSV) for the shard writer and for reading real Drive360 data directly.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from semdrive.contracts import DRIVELET_HORIZONS_S as HORIZONS_S
from semdrive.contracts import RATE_HZ
from semdrive.dataset.encoding import encode_semantic_features
from semdrive.recording.schema import HERE_COLUMNS

TARGET_COLUMNS = ("canSteering", "canSpeed")
DISTANCE_COLUMNS = ("hereSignal", "herePedestrian", "hereYield", "hereIntersection")


@dataclass(frozen=True)
class SampleSpec:
    history: int = 4  # K observations
    stride: int = 1  # rows between history observations
    renders: tuple[str, ...] = ("here", "tomtom")  # render columns to include


@dataclass
class IndexReport:
    candidates: int = 0
    samples: int = 0
    skipped: Counter = field(default_factory=Counter)

    def summary(self) -> str:
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(self.skipped.items()))
        return f"{self.samples}/{self.candidates} rows make samples; skipped: {why or 'none'}"


def subset_membership(table: pd.DataFrame, subsets: Mapping[str, str]) -> pd.DataFrame:
    """Boolean column per subset, from filter expressions over the ``here*`` columns.

    A NaN distance means "none within 250 m" and is read as infinitely far, so
    ``hereIntersection > 100`` holds when no intersection is near. A column the
    table lacks (a CSV without some ``here*`` feature) reads as all NaN.
    """
    view = table.copy()
    for column in HERE_COLUMNS:
        if column not in view:
            view[column] = np.nan
    for column in DISTANCE_COLUMNS:
        view[column] = view[column].fillna(np.inf)
    out = pd.DataFrame(index=table.index)
    for name, expression in subsets.items():
        result = view.eval(expression, engine="python")
        if np.isscalar(result):
            result = pd.Series(bool(result), index=table.index)
        out[name] = pd.Series(result, index=table.index).fillna(False).astype(bool)
    return out


def sample_index(
    table: pd.DataFrame, spec: SampleSpec, report: IndexReport | None = None
) -> np.ndarray:
    """Row positions t that make a valid sample (``table`` sorted by route, chapter, frame)."""
    report = report if report is not None else IndexReport()
    span_back = (spec.history - 1) * spec.stride
    span_ahead = max(HORIZONS_S) * RATE_HZ
    keys = table["route"].astype(str) + "\x00" + table["chapter"].astype(str)
    frame = table["frame"].to_numpy()
    image_ok = table["image_ok"].to_numpy() if "image_ok" in table else np.ones(len(table), bool)
    targets_ok = table[list(TARGET_COLUMNS)].notna().all(axis=1).to_numpy()
    positions = []
    for _, rows in table.groupby(keys, sort=False).indices.items():
        rows = np.sort(rows)
        for i in range(len(rows)):
            report.candidates += 1
            if i < span_back or i + span_ahead >= len(rows):
                report.skipped["at a chapter edge"] += 1
                continue
            history = rows[i - span_back : i + 1 : spec.stride]
            future = rows[i + np.asarray(HORIZONS_S) * RATE_HZ]
            expected = frame[rows[i]] + np.arange(-span_back, span_ahead + 1)
            if not np.array_equal(frame[rows[i - span_back : i + span_ahead + 1]], expected):
                report.skipped["with missing frames"] += 1
            elif not image_ok[history].all():
                report.skipped["with a missing or corrupt image"] += 1
            elif not targets_ok[future].all():
                report.skipped["without CAN targets"] += 1
            else:
                positions.append(rows[i])
    report.samples = len(positions)
    return np.asarray(positions, dtype=np.int64)


class SampleAssembler:
    """Builds the files of one sample (WebDataset fields) from the raw layout."""

    def __init__(
        self,
        table: pd.DataFrame,
        spec: SampleSpec,
        recordings_root: Path | str,
        renders_root: Path | str | None,
        subsets: Mapping[str, str],
    ) -> None:
        self.table = table.reset_index(drop=True)
        self.spec = spec
        self.recordings_root = Path(recordings_root)
        self.renders_root = Path(renders_root) if renders_root is not None else None
        self.features = encode_semantic_features(self.table).values
        self.membership = subset_membership(self.table, subsets)
        self.targets = self.table[list(TARGET_COLUMNS)].to_numpy(dtype=np.float32)

    def key(self, t: int) -> str:
        row = self.table.iloc[t]
        return f"{row['route']}-{int(row['chapter'])}-{int(row['frame']):05d}"

    def history_rows(self, t: int) -> np.ndarray:
        back = (self.spec.history - 1) * self.spec.stride
        return np.arange(t - back, t + 1, self.spec.stride)

    def target(self, t: int) -> np.ndarray:
        """(3, 2): steering (deg) and speed (km/h) at t+1, t+2, t+3 s."""
        return self.targets[t + np.asarray(HORIZONS_S) * RATE_HZ]

    def meta(self, t: int) -> dict:
        row = self.table.iloc[t]
        distances = {
            c: (None if pd.isna(row.get(c)) else float(row[c]))
            for c in DISTANCE_COLUMNS
            if c in row
        }
        return {
            "route": str(row["route"]),
            "chapter": int(row["chapter"]),
            "frame": int(row["frame"]),
            "time": float(row["time"]),
            "subsets": [name for name in self.membership if self.membership.at[t, name]],
            "distances_m": distances,
            "speed_limit_kmh": None
            if pd.isna(row.get("hereSpeedLimit"))
            else float(row["hereSpeedLimit"]),
            "current": [float(v) for v in self.targets[t]],
        }

    def assemble(self, t: int) -> dict[str, bytes | str]:  # "__key__" is the one str
        """The WebDataset fields of the sample ending at row t."""
        rows = self.history_rows(t)
        sample: dict[str, bytes | str] = {"__key__": self.key(t)}
        camera = self.table["cameraFront"].to_numpy()
        for k, r in enumerate(rows):
            sample[f"cam.{k}.jpg"] = (self.recordings_root / camera[r]).read_bytes()
        for render in self.spec.renders:
            if render not in self.table or self.renders_root is None:
                continue
            paths = self.table[render].to_numpy()
            for k, r in enumerate(rows):
                sample[f"{render}.{k}.png"] = (self.renders_root / paths[r]).read_bytes()
        sample["feat.npy"] = _npy(self.features[rows])
        sample["target.npy"] = _npy(self.target(t))
        sample["meta.json"] = json.dumps(self.meta(t), sort_keys=True).encode()
        return sample


def _npy(array: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array, dtype=np.float32), allow_pickle=False)
    return buffer.getvalue()
