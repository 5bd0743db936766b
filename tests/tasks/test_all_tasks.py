"""A conformance check every registered task passes the moment it is registered."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server import make_env
from cw_server.sim.controller import ActionError
from cw_server.tasks.registry import TASKS

MODALITIES = (POINTCLOUD, tactile_force_field_key("right"), tactile_force_field_key("left"))


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_task_conforms(task_id):
    env = make_env(task_id, modalities=MODALITIES, seed=0)
    try:
        spec = env.task.spec
        assert spec.task_id == task_id and spec.action_dim == (6 if spec.category == "insertion" else 7)
        obs, info = env.reset()
        assert not env.scene.completed(env.world)
        rng = np.random.default_rng(0)
        actions = rng.uniform(-0.3, 0.3, size=(3, spec.action_dim))
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(action)
            for key in MODALITIES:
                assert env.observation_space[key].contains(obs[key]) and np.isfinite(obs[key]).all(), key
        state = env.get_state()
        with pytest.raises(ActionError):
            env.step(np.full(spec.action_dim, np.nan))
        np.testing.assert_array_equal(env.get_state().to_vector(), state.to_vector())
        replays = []
        for _ in range(2):
            env.reset(options={"state": state})
            for action in actions:
                env.step(action)
            replays.append(env.get_state().to_vector())
        np.testing.assert_array_equal(replays[0], replays[1])
    finally:
        env.close()
