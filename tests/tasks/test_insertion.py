"""The three insertion tasks: randomisation, expert, and the tight fit that jams when misaligned."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data.rollout import run_expert_episode
from cw_server.env import ContactWorldEnv
from cw_server.tasks.insertion import InsertionTask
from cw_server.tasks.registry import make_task

INSERTION = ("insertion_usb", "insertion_peg", "insertion_power")


def _tilt_deg(pose: np.ndarray) -> float:
    return float(np.degrees(2 * np.arccos(min(1.0, abs(pose[6])))))


@pytest.mark.parametrize("task_id", INSERTION)
def test_reset_randomises_socket_position_and_plug_rotation_within_the_paper_ranges(task_id):
    env = make_env(task_id)
    try:
        sockets, tilts = [], []
        for seed in range(4):
            env.reset(seed=seed)
            socket = np.array(env.world.client.getBasePositionAndOrientation(env.task.socket)[0])
            sockets.append(socket[:2] - env.task.randomisation.socket_nominal)
            tilts.append(_tilt_deg(env.world.object_pose()))
            assert not env.task.completed(env.world)
            assert env.action_space.shape == (6,)
        sockets = np.array(sockets)
        assert np.abs(sockets).max() <= 0.05 and np.ptp(sockets, axis=0).min() > 0.005
        assert max(tilts) <= 10.5 and np.ptp(tilts) > 1.0
    finally:
        env.close()


@pytest.mark.parametrize("task_id", INSERTION)
def test_the_noisy_expert_seats_the_plug(task_id):
    env = make_env(task_id)
    try:
        for seed in (0, 1):
            episode = run_expert_episode(env, seed, 0.1, env.task.spec.max_episode_steps)
            assert episode.completed and env.task.completed(env.world), f"seed {seed}"
    finally:
        env.close()


def _push_straight_down(tilt_deg: float) -> tuple[float, bool]:
    """Centre a plug held at a fixed tilt over the hole, push it down without aligning it;
    return how deep the tip got (m below the socket top) and whether it seated."""
    base = make_task("insertion_usb")
    randomisation = replace(base.randomisation, plug_rotation_deg=0.0, socket_range=0.0)
    env = ContactWorldEnv(InsertionTask(base.spec, base.geometry, randomisation), seed=0)
    try:
        env.reset()
        client, plug = env.world.client, env.task.plug
        pose = env.world.object_pose()
        tilt = client.getQuaternionFromEuler([0.0, np.deg2rad(tilt_deg), 0.0])
        client.resetBasePositionAndOrientation(plug, pose[:3].tolist(), tilt)
        socket = np.array(client.getBasePositionAndOrientation(env.task.socket)[0])
        for _ in range(45):
            offset = socket[:2] - env.world.object_pose()[:2]
            action = np.zeros(6)
            action[:2] = np.clip(offset / 0.01, -0.2, 0.2)
            action[2] = -0.2 if np.linalg.norm(offset) < 0.0005 else 0.0
            env.step(action)
        tip = env.world.object_pose()[2] - base.geometry.tip_size[2] / 2
        return base.geometry.socket_depth - tip, env.task.completed(env.world)
    finally:
        env.close()


def test_an_aligned_plug_goes_in_and_a_tilted_one_jams():
    depth = make_task("insertion_usb").geometry.socket_depth
    aligned_depth, aligned_seated = _push_straight_down(0.0)
    tilted_depth, tilted_seated = _push_straight_down(8.0)
    assert aligned_seated and aligned_depth > 0.9 * depth
    assert not tilted_seated and tilted_depth < 0.8 * depth
