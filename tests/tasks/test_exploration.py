"""Exploration tasks: a block found by touch under an opaque cover, and sorting a cube into
a bin under normal and dim light."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import FINGERS, FRONT, WRIST, tactile_force_field_key
from cw_server import make_env
from cw_server.data.experts.base import NoisyExpert
from cw_server.data.experts.registry import make_expert
from cw_server.sim.cameras import CameraSpec, render
from tests.conftest import replay

SEARCH, NORMAL, DIM = "exploration_search", "exploration_sorting_normal", "exploration_sorting_dim"
FIELDS = tuple(tactile_force_field_key(f) for f in FINGERS)


def _expert(env, seed: int) -> NoisyExpert:
    agent = NoisyExpert(make_expert(env.task), scale=0.1)
    agent.reset(env.world, np.random.default_rng(seed))
    return agent


def _run_expert(env, agent, max_steps: int | None = None) -> int | None:
    """Steps until the task is completed (its count) or None."""
    for t in range(max_steps or env.task.spec.max_episode_steps):
        env.step(agent.act(env.world))
        if env.scene.completed(env.world):
            return t + 1
    return None


def test_search_hides_the_block_at_one_of_two_x_positions():
    env = make_env(SEARCH, seed=0)
    try:
        xs = set()
        for seed in range(6):
            env.reset(seed=seed)
            xs.add(round(float(env.world.object_pose()[0]), 3))
            assert not env.scene.completed(env.world)
            np.testing.assert_allclose(env.world.robot.finger_positions(), 0.04, atol=2e-3)  # open
        nominal = env.task.geometry.nominal_x
        assert xs == {round(nominal, 3), round(nominal + 0.05, 3)}
        assert env.task.spec.action_dim == 7 and env.task.spec.category == "exploration"
    finally:
        env.close()


def test_sorting_randomises_placement_and_dims_the_light():
    lights = {}
    for task_id in (NORMAL, DIM):
        env = make_env(task_id, seed=0)
        try:
            poses, lights[task_id] = [], []
            for seed in range(4):
                env.reset(seed=seed)
                assert not env.scene.completed(env.world)
                poses.append(env.world.object_pose())
                lights[task_id].append(env.world.scene.light_color)
                np.testing.assert_array_equal(env.get_state().task_state, env.world.scene.light_color)
            poses = np.array(poses)
            assert np.ptp(poses[:, :2], axis=0).min() > 0.005  # placements differ in x and y
            assert len({tuple(p[3:].round(4)) for p in poses}) == 4  # and in yaw
        finally:
            env.close()
    assert np.max(lights[DIM]) < 0.3 * np.min(lights[NORMAL])


@pytest.mark.parametrize("task_id,seeds", [(SEARCH, (0, 1)), (NORMAL, (0, 1)), (DIM, (0, 1))])
def test_the_noisy_expert_completes(task_id, seeds):
    env = make_env(task_id, seed=0)
    try:
        for seed in seeds:
            env.reset(seed=seed)
            steps = _run_expert(env, _expert(env, seed))
            assert steps is not None, f"{task_id} seed {seed} not completed"
    finally:
        env.close()


def test_the_hidden_block_is_invisible_to_the_cameras_but_felt_by_the_gel():
    env = make_env(SEARCH, modalities=(FRONT, WRIST, *FIELDS), seed=0)
    client = env.world.client
    try:
        far, _ = env.reset(seed=0)
        near, _ = env.reset(seed=1)
        assert abs(env.world.object_pose()[0] - env.task.geometry.nominal_x) < 1e-3
        for key in FIELDS:
            assert not near[key].any()
        # The block at the nominal position is felt on the first probe.
        agent = _expert(env, 1)
        obs = None
        while agent.expert.phase != "lift":
            obs, *_ = env.step(agent.act(env.world))
            assert env._t < 60
        for key in FIELDS:
            assert obs[key][..., 0].sum() > 5.0, key
        # Yet the two positions look exactly the same, at the start and with the block in
        # the grasp, and so does an empty cover.
        for key in (FRONT, WRIST):
            np.testing.assert_array_equal(far[key], near[key])
        client.resetBasePositionAndOrientation(env.scene.block, [0.3, 0.3, 0.0125], [0, 0, 0, 1])
        empty = env.suite.observe(env.world)
        for x in env.task.geometry.candidates():
            client.resetBasePositionAndOrientation(env.scene.block, [x, 0.0, 0.0125], [0, 0, 0, 1])
            seen = env.suite.observe(env.world)
            for key in (FRONT, WRIST):
                np.testing.assert_array_equal(seen[key], empty[key])
    finally:
        env.close()


def _front_mean(env) -> float:
    """Mean intensity of the front view rendered as observations are, with the task's light."""
    image = render(env.world.client, CameraSpec(width=128, height=128), env.suite.front_pose, with_depth=False,
                   light_color=env.world.scene.light_color)
    return float(image.rgb.mean())


def test_dim_images_are_much_darker_than_normal_ones():
    means = {}
    for task_id in (NORMAL, DIM):
        env = make_env(task_id, seed=0)
        try:
            means[task_id] = []
            for seed in range(3):
                env.reset(seed=seed)
                means[task_id].append(_front_mean(env))
        finally:
            env.close()
    assert min(means[NORMAL]) > 80.0
    assert max(means[DIM]) < 0.25 * min(means[NORMAL])


@pytest.mark.parametrize("task_id,seed,warmup", [(SEARCH, 1, 28), (DIM, 2, 40)])
def test_a_restored_mid_episode_state_replays_bit_identically(task_id, seed, warmup):
    env = make_env(task_id, modalities=(FIELDS[0],), seed=0)
    try:
        env.reset(seed=seed)
        agent = _expert(env, seed)
        for _ in range(warmup):  # to the grasp: the replay starts in contact
            env.step(agent.act(env.world))
        state = env.get_state()
        light = env.world.scene.light_color
        actions = [agent.act(env.world) for _ in range(6)]

        def replayed() -> tuple[np.ndarray, np.ndarray]:
            vectors, fields = replay(env, state, actions, probe=lambda env, obs: obs[FIELDS[0]])
            assert env.world.scene.light_color == light  # restored with the state, not redrawn
            return vectors, np.array(fields)

        first = replayed()
        env.reset(seed=5)  # an unrelated episode in between
        env.step(np.r_[np.ones(6), 1.0])
        second = replayed()
        np.testing.assert_array_equal(first[0], second[0])
        np.testing.assert_array_equal(first[1], second[1])
        assert np.abs(np.diff(first[0], axis=0)).max() > 1e-3, "the replay must actually move"
        assert first[1][..., 0].sum(axis=(1, 2)).min() > 5.0, "the replay must stay in contact"
    finally:
        env.close()
