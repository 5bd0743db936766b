"""How a restored state continues the live run it was taken from.

The independent truth is the live expert run itself, never restored. Out of contact a
restore continues it bit for bit; mid-contact Bullet's persistent contact manifolds are
lost (see `cw_server.sim.world`), and the documented bound on the first step's difference
must hold for every task.
"""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data.demonstration import run_expert_episode
from cw_server.tasks.registry import TASKS
from cw_server.tasks.success import pose_errors

LIVE_STEPS = 100  # expert steps recorded live (every expert grasps within them)
REPLAY_STEPS = 10
# Documented in README ("Restoring a state"): after one step from a state restored
# mid-contact, the object is within these of the live run (measured: at most 0.43 mm, 0.95 deg).
FIRST_STEP_POSITION_BOUND = 0.001  # m
FIRST_STEP_ORIENTATION_BOUND = 2.0  # deg


def _live_episode(task_id: str):
    env = make_env(task_id)
    try:
        return run_expert_episode(env, seed=5, noise=0.1, max_steps=LIVE_STEPS)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ["disassembly_barbed_spike", "screwing_nut"])
def test_a_state_restored_out_of_contact_continues_the_live_run_exactly(task_id):
    episode = _live_episode(task_id)
    assert episode.states[0].pad_forces.sum() == 0.0, "the open hand touches nothing at the start"
    env = make_env(task_id)
    try:
        env.reset(options={"state": episode.states[0]})
        for j in range(REPLAY_STEPS):
            env.step(episode.actions[j])
            np.testing.assert_array_equal(env.get_state().to_vector(), episode.states[j + 1].to_vector(),
                                          err_msg=f"step {j}")
        assert not np.array_equal(episode.states[REPLAY_STEPS].ee_pose, episode.states[0].ee_pose)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_a_state_restored_mid_contact_stays_within_the_documented_bound(task_id):
    episode = _live_episode(task_id)
    forces = [state.pad_forces.sum() for state in episode.states[: episode.steps - 1]]
    k = int(np.argmax(forces))
    assert forces[k] > 10.0, "the restored state must be taken in contact"
    env = make_env(task_id)
    try:
        env.reset(options={"state": episode.states[k]})
        env.step(episode.actions[k])
        restored, live = env.get_state(), episode.states[k + 1]
        errors = pose_errors({"object_pose": restored.object_pose, "ee_pose": restored.ee_pose},
                             {"object_pose": live.object_pose, "ee_pose": live.ee_pose})
        assert errors.object_position < FIRST_STEP_POSITION_BOUND
        assert errors.object_orientation_deg < FIRST_STEP_ORIENTATION_BOUND
    finally:
        env.close()
