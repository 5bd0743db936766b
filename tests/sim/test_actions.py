"""Malformed actions raise a clear error and change nothing; valid ones are clipped."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server.sim.controller import ActionError


@pytest.mark.parametrize("action", [
    np.full(6, np.nan), np.array([0, 0, np.inf, 0, 0, 0]), np.zeros(7), np.zeros(5), np.zeros((2, 6)),
    "forward", None, [0, 0, 0, 0, 0, "x"],
])
def test_bad_actions_are_rejected_and_change_no_state(env, action):
    before = env.get_state().to_vector()
    with pytest.raises(ActionError):
        env.step(action)
    np.testing.assert_array_equal(env.get_state().to_vector(), before)


def test_actions_are_clipped_to_the_unit_box(env):
    start = env.world.ee_pose()[:3]
    env.step(np.array([0, 0, 5.0, 0, 0, 0]))  # clipped to +1: at most 1 cm per step
    env.step(np.array([0, 0, 5.0, 0, 0, 0]))
    rise = env.world.ee_pose()[2] - start[2]
    assert 0.005 < rise <= 0.021
