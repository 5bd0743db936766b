"""Spaces from the wire's specs: gymnasium's where installed, and the thin client's stand-in
Box and Dict, which mean what gymnasium's do (tests/client/test_thin_client.py plays an
episode on them with gymnasium hidden)."""
from __future__ import annotations

import numpy as np
from gymnasium import spaces

from cw_client.shared.modalities import MODALITY_SPECS
from cw_client.spaces import Box, Dict, box_from_spec, dict_from_spec

ACTION = {"shape": [6], "dtype": "<f4", "low": -1.0, "high": 1.0}


def test_wire_specs_become_gymnasium_spaces_with_the_specs_bounds():
    action = box_from_spec(ACTION)
    cloud = box_from_spec(MODALITY_SPECS["pointcloud"].describe())
    image = box_from_spec(MODALITY_SPECS["wrist"].describe())
    assert isinstance(action, spaces.Box) and action.shape == (6,) and action.dtype == np.float32
    assert (action.low.min(), action.high.max()) == (-1.0, 1.0)
    assert np.isneginf(cloud.low).all() and np.isposinf(cloud.high).all()  # nil bounds: unbounded
    assert (image.low.min(), image.high.max(), image.dtype) == (0, 255, np.uint8)
    observation = dict_from_spec({key: MODALITY_SPECS[key].describe() for key in ("wrist", "pointcloud")})
    assert isinstance(observation, spaces.Dict) and set(observation) == {"wrist", "pointcloud"}


def test_the_stand_in_boxes_agree_with_gymnasiums():
    for spec in (ACTION, *(s.describe() for s in MODALITY_SPECS.values())):
        real = box_from_spec(spec)
        thin = Box(real.low, real.high, real.shape, real.dtype)
        assert (thin.shape, thin.dtype) == (real.shape, real.dtype)
        np.testing.assert_array_equal(thin.low, real.low)
        np.testing.assert_array_equal(thin.high, real.high)
        thin.seed(1)
        real.seed(1)
        assert real.contains(thin.sample()) and thin.contains(real.sample())


def test_a_stand_in_box_bounds_samples_and_reproduces():
    action = Box(-1.0, 1.0, (6,), np.float32)
    image = Box(0, 255, (4, 4, 3), np.uint8)
    action.seed(3)
    first = action.sample()
    action.seed(3)
    assert np.array_equal(first, action.sample()) and action.contains(first) and first.dtype == np.float32
    assert not action.contains(np.ones(5, np.float32)) and not action.contains(np.full(6, 1.5, np.float32))
    assert image.contains(image.sample()) and not image.contains(np.full((4, 4, 3), -1.0))


def test_a_stand_in_dict_holds_exactly_its_keys():
    space = Dict({"action": Box(-1.0, 1.0, (6,), np.float32), "wrist": Box(0, 255, (2, 2, 3), np.uint8)})
    space.seed(0)
    sample = space.sample()
    assert list(space) == ["action", "wrist"] and space.contains(sample)
    assert not space.contains({"action": sample["action"]})
