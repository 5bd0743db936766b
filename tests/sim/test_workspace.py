"""The commanded end-effector target stays in the task's workspace box: pushing outward
stops at a face and slides along it, and every expert still completes inside its box."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import EXPERT_NOISE, load_pairs
from cw_server.sim.controller import Workspace
from cw_server.sim.state import SimState
from cw_server.tasks.registry import TASKS, make_task

TRACKING = 0.005  # m: how far the measured hand may lag behind a target resting on a face


def test_a_push_outward_stops_at_the_face_and_slides_along_it(env):
    box = env.task.spec.workspace
    for _ in range(25):  # 25 cm of +x: far past the face
        env.step(np.array([1.0, 0, 0, 0, 0, 0]))
    target, hand = env.world.controller.target_position, env.world.ee_pose()[:3]
    assert target[0] == box.high[0]
    assert box.high[0] - TRACKING < hand[0] < box.high[0] + TRACKING
    rise = target[2]
    for _ in range(3):  # along the face: z still moves, x stays put
        env.step(np.array([1.0, 0, 1.0, 0, 0, 0]))
    assert env.world.controller.target_position[0] == box.high[0]
    assert env.world.controller.target_position[2] > rise + 0.015
    for _ in range(25):
        env.step(np.array([0, -1.0, 1.0, 0, 0, 0]))
    target, hand = env.world.controller.target_position, env.world.ee_pose()[:3]
    assert (target[1], target[2]) == (box.low[1], box.high[2])
    assert np.all(hand > np.array(box.low) - TRACKING) and np.all(hand < np.array(box.high) + TRACKING)


def test_a_workspace_needs_low_below_high():
    with pytest.raises(ValueError):
        Workspace((0.0, 0.0, 0.0), (0.1, 0.0, 0.1))
    assert Workspace((0.0, 0.0, 0.0), (0.1, 0.1, 0.1)).clip(np.array([0.2, -1.0, 0.05])).tolist() == [0.1, 0.0, 0.05]


@pytest.mark.parametrize("task_id", list(TASKS))
def test_every_held_out_pair_state_lies_in_its_workspace(task_id):
    box = make_task(task_id).spec.workspace
    pairs = load_pairs(task_id)
    for vector in np.concatenate([pairs.arrays["initial_state"], pairs.arrays["goal_state"]]):
        _, ee_pose = SimState.derived_poses(vector)
        assert box.contains(ee_pose[:3]), (task_id, ee_pose[:3], box)


@pytest.mark.parametrize("task_id, seed", [("insertion_usb", 0), ("insertion_usb", 1),
                                           ("disassembly_barbed_flat", 0), ("exploration_sorting_normal", 1),
                                           ("screwing_valve", 0)])
def test_the_expert_still_completes_inside_its_workspace(task_id, seed):
    env = make_env(task_id)
    try:
        episode = run_expert_episode(env, seed, EXPERT_NOISE, env.task.spec.max_episode_steps)
    finally:
        env.close()
    assert episode.completed
    # the box never confined the expert: its hand stayed at least 1 cm inside every face
    box = env.task.spec.workspace
    hands = np.array([state.ee_pose[:3] for state in episode.states])
    assert (np.all(hands.min(axis=0) > np.array(box.low) + 0.01)
            and np.all(hands.max(axis=0) < np.array(box.high) - 0.01))
