"""ModalitySpec says what a key holds (kind, finger, bounds), so no code parses key strings."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import (
    ACTION_SPEC,
    ALL_MODALITIES,
    DEPTH,
    FINGERS,
    FORCE_FIELD,
    MODALITY_SPECS,
    POINTS,
    RGB,
    tactile_key,
)


def test_each_key_names_its_kind_and_finger():
    assert len(ALL_MODALITIES) == 3 + 3 * len(FINGERS)
    for key, spec in MODALITY_SPECS.items():
        assert spec.key == key
        if spec.tactile:
            assert tactile_key(spec.kind, spec.finger) == key and spec.finger in FINGERS
        else:
            assert spec.finger is None and spec.kind in (RGB, POINTS)
    assert {MODALITY_SPECS[tactile_key(kind, "left")].kind for kind in (DEPTH, RGB, FORCE_FIELD)} == {
        DEPTH, RGB, FORCE_FIELD}
    with pytest.raises(ValueError, match="no tactile key"):
        tactile_key("sonar", "right")


def test_bounds_follow_the_dtype_and_travel_in_describe():
    for spec in MODALITY_SPECS.values():
        described = spec.describe()
        assert described == {"shape": list(spec.shape), "dtype": spec.dtype.str, "low": spec.low, "high": spec.high}
        if spec.dtype == np.uint8:
            assert (spec.low, spec.high) == (0, 255)
        else:
            assert spec.dtype == np.float32 and spec.low is None and spec.high is None


def test_the_action_spec_is_the_wire_form_and_the_clip_of_every_action():
    assert ACTION_SPEC.describe(7) == {"shape": [7], "dtype": "<f4", "low": -1.0, "high": 1.0}
    np.testing.assert_array_equal(ACTION_SPEC.clip(np.array([-3.0, 0.5, 2.0])), [-1.0, 0.5, 1.0])
