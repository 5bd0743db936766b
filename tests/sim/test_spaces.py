"""Observation and action spaces, shapes and dtypes; only requested modalities are computed."""
from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cw_client.shared.modalities import (
    ALL_MODALITIES,
    DEFAULT_MODALITIES,
    MODALITY_SPECS,
    POINTCLOUD,
    WRIST,
    tactile_force_field_key,
)
from cw_server import make_env
from cw_server.tasks.registry import TASKS


def test_all_six_observations_have_the_paper_shapes_and_dtypes():
    env = make_env("insertion_usb", modalities=ALL_MODALITIES, seed=1)
    try:
        obs, info = env.reset()
        assert set(obs) == set(ALL_MODALITIES)
        for key, value in obs.items():
            spec = MODALITY_SPECS[key]
            assert value.shape == spec.shape, key
            assert value.dtype == spec.dtype, key
            assert env.observation_space[key].contains(value), key
            assert np.all(np.isfinite(value)), key
        assert env.action_space.shape == (6,)
        assert set(info) >= {"object_pose", "ee_pose", "t"}
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert info["t"] == 1 and not terminated and not truncated and reward == 0.0
    finally:
        env.close()


def test_gymnasium_env_checker_passes():
    env = make_env("insertion_usb", modalities=(tactile_force_field_key("right"),), seed=0)
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_every_task_is_a_gymnasium_id_that_passes_check_env(task_id):
    """`ContactWorld/<task>-v0` (cw_server/gym_registration.py, registered by `import cw_server`):
    the session's modalities by default; the checker also remakes it from its spec."""
    env = gymnasium.make(f"ContactWorld/{task_id}-v0")
    try:
        assert env.unwrapped.task.spec.task_id == task_id and env.unwrapped.modalities == DEFAULT_MODALITIES
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        unexpected = [str(w.message) for w in caught if "infinity" not in str(w.message)]  # metres: unbounded
        assert unexpected == []
    finally:
        env.close()
    chosen = gymnasium.make(f"ContactWorld/{task_id}-v0", modalities=[WRIST])
    try:
        assert list(chosen.observation_space) == [WRIST]
    finally:
        chosen.close()


def test_pointcloud_and_force_field_world_computes_no_tactile_images(monkeypatch):
    from cw_server.sim.tactile.sensor import TactileSensor

    def forbidden(*args, **kwargs):
        raise AssertionError("tactile depth/RGB computed although not requested")

    monkeypatch.setattr(TactileSensor, "depth", forbidden)
    monkeypatch.setattr(TactileSensor, "rgb", forbidden)
    env = make_env("insertion_usb", modalities=(POINTCLOUD, tactile_force_field_key("right")), seed=0)
    try:
        obs, _ = env.reset()
        obs, *_ = env.step(np.zeros(6))
        assert set(obs) == {POINTCLOUD, tactile_force_field_key("right")}
    finally:
        env.close()


def test_unknown_modality_is_refused():
    import pytest

    with pytest.raises(ValueError, match="unknown modalities"):
        make_env("insertion_usb", modalities=("sonar",))
    with pytest.raises(KeyError, match="unknown task"):
        make_env("insertion_nothing")


def test_the_local_spaces_and_the_served_spec_state_the_same_bounds():
    from cw_server.service.catalogue import observation_spec

    env = make_env("insertion_usb", modalities=ALL_MODALITIES, seed=0)
    try:
        served = observation_spec(ALL_MODALITIES)
        for key in ALL_MODALITIES:
            box, spec = env.observation_space[key], served[key]
            low = -np.inf if spec["low"] is None else spec["low"]
            high = np.inf if spec["high"] is None else spec["high"]
            assert np.all(box.low == low) and np.all(box.high == high), key
            assert list(box.shape) == spec["shape"] and box.dtype.str == spec["dtype"], key
    finally:
        env.close()
