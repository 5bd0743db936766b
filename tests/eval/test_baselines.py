"""The no-model baselines do what their names say, in the simulator."""
from __future__ import annotations

import numpy as np

from cw_server import make_env
from cw_server.data.pairs import load_pairs
from cw_server.eval.baselines import BASELINES
from cw_server.eval.play import play_pair
from cw_server.sim.state import SimState


def _closed_grip_pair(task_id: str):
    env = make_env(task_id)
    like = env.get_state()
    for pair in load_pairs(task_id):
        initial = SimState.from_vector(pair.initial_state, like=like)
        if initial.gripper_command[0] > 0.5:
            return env, pair, initial
    raise AssertionError("no pair starts with a closed gripper")


def test_hold_keeps_a_grasp_that_zero_actions_let_go():
    env, pair, initial = _closed_grip_pair("disassembly_barbed_spike")
    try:
        openings = {}
        for name in ("zero", "hold"):
            play_pair(env, pair, BASELINES[name](pair, initial, np.random.default_rng(0)), steps=5)
            openings[name] = env.world.robot.finger_positions().mean()
            np.testing.assert_allclose(env.get_state().ee_pose[:3], initial.ee_pose[:3], atol=0.01)
        assert openings["zero"] > openings["hold"] + 0.005  # zero opens each finger towards 20 mm
        assert env.world.controller.gripper_command == initial.gripper_command[0]
    finally:
        env.close()


def test_random_is_seeded_and_moves_the_arm():
    env, pair, initial = _closed_grip_pair("disassembly_barbed_spike")
    try:
        ends = []
        for _ in range(2):
            play_pair(env, pair, BASELINES["random"](pair, initial, np.random.default_rng(3)), steps=5)
            ends.append(env.get_state().to_vector())
        np.testing.assert_array_equal(ends[0], ends[1])
        assert np.linalg.norm(env.get_state().ee_pose[:3] - initial.ee_pose[:3]) > 1e-3
    finally:
        env.close()
