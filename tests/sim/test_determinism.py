"""A restored state plus the same actions gives the same trajectory, here and in a fresh process."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server import make_env
from cw_server.sim.state import SimState
from tests.conftest import replay

MODALITIES = (POINTCLOUD, tactile_force_field_key("right"))
ACTIONS = np.random.default_rng(7).uniform(-1, 1, size=(8, 6)).round(6)

REPLAY = """
import json, sys
import numpy as np
from cw_server import make_env
from cw_server.sim.state import SimState
payload = json.load(sys.stdin)
env = make_env("insertion_usb", modalities=tuple(payload["modalities"]), seed=0)
env.reset()
state = SimState.from_vector(np.array(payload["state"]), like=env.get_state())
obs, _ = env.reset(options={"state": state})
states, fields = [], []
for action in payload["actions"]:
    obs, *_ = env.step(np.array(action))
    states.append(env.get_state().to_vector().tolist())
    fields.append(obs[payload["modalities"][1]].tolist())
with open(payload["out"], "w") as out:  # stdout carries PyBullet banners
    json.dump({"states": states, "fields": fields}, out)
"""


def _replay(env, state: SimState) -> tuple[np.ndarray, np.ndarray]:
    """State vectors and force fields of ACTIONS replayed from STATE."""
    states, fields = replay(env, state, ACTIONS, probe=lambda env, obs: obs[MODALITIES[1]])
    return states, np.array(fields)


def _start_state(env) -> SimState:
    env.reset(seed=3)
    for action in ACTIONS[:3]:
        env.step(action)
    return env.get_state()


def test_restore_and_replay_is_bit_identical_in_the_same_process():
    env = make_env("insertion_usb", modalities=MODALITIES, seed=0)
    try:
        state = _start_state(env)
        first = _replay(env, state)
        env.reset(seed=11)  # an unrelated episode in between must not leak into the replay
        env.step(np.ones(6))
        second = _replay(env, state)
        np.testing.assert_array_equal(first[0], second[0])
        np.testing.assert_array_equal(first[1], second[1])
        assert np.abs(np.diff(first[0], axis=0)).max() > 1e-3, "the replay must actually move"
    finally:
        env.close()


def test_restore_and_replay_is_bit_identical_in_a_fresh_process(tmp_path):
    env = make_env("insertion_usb", modalities=MODALITIES, seed=0)
    try:
        state = _start_state(env)
        here_states, here_fields = _replay(env, state)
    finally:
        env.close()
    out = tmp_path / "replay.json"
    payload = {"modalities": list(MODALITIES), "state": state.to_vector().tolist(), "actions": ACTIONS.tolist(),
               "out": str(out)}
    subprocess.run([sys.executable, "-c", REPLAY], input=json.dumps(payload), capture_output=True,
                   text=True, check=True, timeout=120)
    there = json.loads(out.read_text())
    np.testing.assert_array_equal(here_states, np.array(there["states"]))
    np.testing.assert_array_equal(here_fields, np.array(there["fields"], dtype=np.float32))


def test_a_restored_state_reads_back_equal():
    env = make_env("insertion_usb", seed=0)
    try:
        state = _start_state(env)
        env.set_state(state)
        restored = env.get_state()
        for name in ("robot_positions", "robot_velocities", "body_poses", "body_velocities", "target_pose",
                     "gripper_command", "motion_reference", "pad_forces"):
            np.testing.assert_allclose(getattr(restored, name), getattr(state, name), atol=1e-9, err_msg=name)
    finally:
        env.close()


def test_a_restored_state_renders_the_observation_it_was_taken_with():
    env = make_env("insertion_usb", modalities=MODALITIES, seed=0)
    try:
        env.reset(seed=3)
        for action in ACTIONS[:3]:
            obs, *_ = env.step(action)
        state = env.get_state()
        restored, _ = env.reset(options={"state": state})
        for key in MODALITIES:
            np.testing.assert_array_equal(restored[key], obs[key], err_msg=key)
    finally:
        env.close()
