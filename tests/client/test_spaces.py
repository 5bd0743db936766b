"""The thin client's Box and Dict spaces: Gymnasium's meaning, built from the wire's specs."""
from __future__ import annotations

import numpy as np

from cw_client.modalities import MODALITY_SPECS
from cw_client.spaces import Box, Dict


def test_boxes_from_wire_specs_bound_sample_and_reproduce():
    action = Box.from_spec({"shape": [6], "dtype": "<f4", "low": -1.0, "high": 1.0})
    image = Box.from_spec(MODALITY_SPECS["wrist"].describe())
    cloud = Box.from_spec(MODALITY_SPECS["pointcloud"].describe())
    assert (image.low.min(), image.high.max(), image.dtype) == (0, 255, np.uint8)
    assert np.isneginf(cloud.low).all() and np.isposinf(cloud.high).all()
    action.seed(3)
    first = action.sample()
    action.seed(3)
    assert np.array_equal(first, action.sample()) and action.contains(first) and first.dtype == np.float32
    assert not action.contains(np.ones(5, np.float32)) and not action.contains(np.full(6, 1.5, np.float32))
    assert image.contains(image.sample()) and cloud.contains(cloud.sample())


def test_a_dict_space_holds_exactly_its_keys():
    space = Dict.from_spec({key: MODALITY_SPECS[key].describe() for key in ("pointcloud", "wrist")})
    space.seed(0)
    sample = space.sample()
    assert list(space) == ["pointcloud", "wrist"] and space.contains(sample)
    assert not space.contains({"pointcloud": sample["pointcloud"]})
