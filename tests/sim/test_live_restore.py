"""A state restored mid-contact continues exactly as the live run it was taken from.

The independent truth is the live expert run itself (never restored): for every task the
state with the firmest grasp is restored into a second, freshly built world, the live
run's next actions are replayed there, and every state must match bit for bit. Bullet's
contact cache used to make this fail by millimetres within one step (see `World`).
"""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data.rollout import run_expert_episode
from cw_server.tasks.registry import TASKS

LIVE_STEPS = 100  # expert steps recorded live (every expert grasps within them)
REPLAY_STEPS = 10


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_a_state_restored_mid_contact_continues_the_live_run_exactly(task_id):
    live, other = make_env(task_id), make_env(task_id)
    try:
        episode = run_expert_episode(live, seed=5, noise=0.1, max_steps=LIVE_STEPS)
        forces = [state.pad_forces.sum() for state in episode.states[: episode.steps - REPLAY_STEPS]]
        k = int(np.argmax(forces))
        assert forces[k] > 10.0, "the restored state must be taken in contact"
        steps = REPLAY_STEPS
        other.reset(options={"state": episode.states[k]})
        moved = 0.0
        for j in range(steps):
            other.step(episode.actions[k + j])
            expected = episode.states[k + j + 1].to_vector()
            np.testing.assert_array_equal(other.get_state().to_vector(), expected, err_msg=f"step {j}")
            moved = max(moved, float(np.abs(expected - episode.states[k].to_vector()).max()))
        assert moved > 1e-4, "the replayed steps must actually move something"
    finally:
        live.close()
        other.close()
