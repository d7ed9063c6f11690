"""Encoding of the semantic map features (the paper's Table I) into the vector n_t.

Every feature is scaled to roughly [-1, 1] and every feature that can be
missing (nothing within 250 m, an unmatched row, a real Drive360 NaN) gets a
``*_missing`` flag beside a neutral value, so "no traffic light ahead" is not
confused with "a traffic light at 0 m". The list of other roads' headings at
the next intersection has no fixed length; it is encoded as the occupancy of
eight 45-degree sectors around the entry heading (order-free, fixed size).

Each encoded dimension belongs to one of the paper's six feature groups, so a
group can be switched off for the feature-group ablation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

DISTANCE_CAP_M = 250.0
SPEED_SCALE_KMH = 100.0
CURVATURE_SCALE_1PM = 0.05  # a 20 m radius maps to 1
HEADING_SECTORS = 8

# The paper's six groups (Table I) and the Drive360 columns of each.
FEATURE_GROUPS: dict[int, tuple[str, ...]] = {
    1: ("hereIntersection", "hereSignal", "herePedestrian", "hereYield"),
    2: ("hereSpeedLimit", "hereFreeFlowSpeed"),
    3: ("hereCurvature",),
    4: ("hereTurnNumber",),
    5: ("hereSegmentExitHeading", "hereSegmentOthersHeading"),
    6: ("here1mHeading", "here5mHeading", "here10mHeading", "here20mHeading", "here50mHeading"),
}
GROUP_NAMES = {
    1: "distances",
    2: "speeds",
    3: "curvature",
    4: "turn number",
    5: "intersection headings",
    6: "future headings",
}


@dataclass(frozen=True)
class EncodedFeatures:
    values: np.ndarray  # (rows, dims) float32
    names: tuple[str, ...]  # one per dim
    groups: np.ndarray  # (dims,) int, the Table I group of each dim


def _with_flag(values: pd.Series, scale: float, fill: float) -> tuple[np.ndarray, np.ndarray]:
    raw = pd.to_numeric(values, errors="coerce").to_numpy(dtype=float)
    missing = ~np.isfinite(raw)
    return np.where(missing, fill, raw / scale), missing.astype(float)


def _sector_occupancy(cells: pd.Series) -> np.ndarray:
    out = np.zeros((len(cells), HEADING_SECTORS))
    width = 360.0 / HEADING_SECTORS
    for row, headings in enumerate(cells):
        for heading in headings or ():
            if np.isfinite(heading):
                sector = int(((heading + 180.0) % 360.0) // width)
                out[row, sector] = 1.0
    return out


def feature_layout() -> tuple[tuple[str, ...], np.ndarray]:
    """Names and groups of the encoded dims, without data (for model configs and docs)."""
    empty = pd.DataFrame({c: pd.Series(dtype=float) for g in FEATURE_GROUPS.values() for c in g})
    empty["hereSegmentOthersHeading"] = pd.Series(dtype=object)
    encoded = encode_semantic_features(empty)
    return encoded.names, encoded.groups


def encode_semantic_features(table: pd.DataFrame) -> EncodedFeatures:
    """Encode the ``here*`` columns of a recording table; missing columns read as missing."""
    n = len(table)
    columns: list[np.ndarray] = []
    names: list[str] = []
    groups: list[int] = []

    def column(name: str) -> pd.Series:
        return table[name] if name in table else pd.Series(np.nan, index=table.index)

    def add(name: str, group: int, values: np.ndarray) -> None:
        columns.append(np.asarray(values, dtype=float).reshape(n))
        names.append(name)
        groups.append(group)

    for name in FEATURE_GROUPS[1]:
        value, missing = _with_flag(column(name), DISTANCE_CAP_M, fill=1.0)
        add(f"{name}_scaled", 1, np.clip(value, 0.0, 1.0))
        add(f"{name}_missing", 1, missing)
    for name in FEATURE_GROUPS[2]:
        value, missing = _with_flag(column(name), SPEED_SCALE_KMH, fill=0.0)
        add(f"{name}_scaled", 2, value)
        add(f"{name}_missing", 2, missing)
    value, missing = _with_flag(column("hereCurvature"), CURVATURE_SCALE_1PM, fill=0.0)
    add("hereCurvature_scaled", 3, np.clip(np.abs(value), 0.0, 2.0))
    add("hereCurvature_missing", 3, missing)
    value, missing = _with_flag(column("hereTurnNumber"), 4.0, fill=0.0)
    add("hereTurnNumber_scaled", 4, value)
    add("hereTurnNumber_missing", 4, missing)
    exit_deg, missing = _with_flag(column("hereSegmentExitHeading"), 1.0, fill=0.0)
    add("hereSegmentExitHeading_sin", 5, np.where(missing > 0, 0.0, np.sin(np.radians(exit_deg))))
    add("hereSegmentExitHeading_cos", 5, np.where(missing > 0, 0.0, np.cos(np.radians(exit_deg))))
    add("hereSegmentExitHeading_missing", 5, missing)
    others = column("hereSegmentOthersHeading")
    others = others.map(lambda v: v if isinstance(v, tuple | list) else ())
    occupancy = _sector_occupancy(others)
    for sector in range(HEADING_SECTORS):
        low = -180 + sector * 360 // HEADING_SECTORS
        add(f"hereSegmentOthersHeading_sector{low:+d}", 5, occupancy[:, sector])
    for name in FEATURE_GROUPS[6]:
        value, missing = _with_flag(column(name), 90.0, fill=0.0)
        add(f"{name}_scaled", 6, np.clip(value, -2.0, 2.0))
        add(f"{name}_missing", 6, missing)

    values = np.stack(columns, axis=1) if columns else np.zeros((n, 0))
    return EncodedFeatures(values.astype(np.float32), tuple(names), np.asarray(groups))
