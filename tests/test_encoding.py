"""The semantic feature vector n_t: fixed size, missing values flagged, groups known."""

from __future__ import annotations

import numpy as np
import pandas as pd

from semdrive.dataset.encoding import FEATURE_GROUPS, encode_semantic_features, feature_layout


def test_layout_is_fixed_and_covers_all_six_groups() -> None:
    names, groups = feature_layout()
    assert len(names) == len(groups) == len(set(names))
    assert set(groups.tolist()) == set(FEATURE_GROUPS)


def test_missing_is_flagged_not_confused_with_zero() -> None:
    table = pd.DataFrame(
        {
            "hereSignal": [0.0, np.nan],
            "hereSpeedLimit": [50.0, 80.0],
            "hereSegmentOthersHeading": [(90.0, -90.0, 179.0), ()],
            "here50mHeading": [90.0, -45.0],
        }
    )
    encoded = encode_semantic_features(table)
    value = dict(zip(encoded.names, encoded.values[0], strict=True))
    other = dict(zip(encoded.names, encoded.values[1], strict=True))
    assert value["hereSignal_scaled"] == 0.0 and value["hereSignal_missing"] == 0.0
    assert other["hereSignal_scaled"] == 1.0 and other["hereSignal_missing"] == 1.0
    assert value["hereSpeedLimit_scaled"] == 0.5
    assert value["hereYield_missing"] == 1.0  # absent column reads as missing
    sectors = [k for k in value if "sector" in k]
    assert sum(value[k] for k in sectors) == 3 and sum(other[k] for k in sectors) == 0
    assert value["here50mHeading_scaled"] == 1.0 and other["here50mHeading_scaled"] == -0.5
    assert encoded.values.dtype == np.float32 and np.isfinite(encoded.values).all()
