"""Simulator faults are detected after a step, end the episode as a failure and say what
happened; clean physics raises none."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.sim.faults import LINEAR_SPEED_LIMIT, PENETRATION_LIMIT, detect_fault


@pytest.fixture
def env():
    env = make_env("exploration_sorting_normal", seed=0)
    env.reset()
    yield env
    env.close()


def test_clean_steps_have_no_fault(env):
    for _ in range(5):
        _, _, _, truncated, info = env.step(np.r_[0, 0, -1.0, 0, 0, 0, -1.0])
        assert "sim_fault" not in info and not truncated


def test_a_body_far_faster_than_physics_allows_ends_the_episode_as_a_failure(env):
    goal = {"object_pose": env.world.object_pose(), "ee_pose": env.world.ee_pose()}  # solved but for the kick
    env.reset(options={"state": env.get_state(), "goal": goal})
    cube = env.world.scene.object_body
    env.world.client.resetBaseVelocity(cube, [0, 0, 10 * LINEAR_SPEED_LIMIT], [0, 0, 0])
    _, reward, terminated, truncated, info = env.step(np.zeros(7))
    assert f"body {cube} moves at" in info["sim_fault"]
    assert (reward, terminated, truncated, info["success"]) == (0.0, False, True, False)


def test_a_body_pushed_deep_into_another_is_a_penetration_fault(env):
    client, cube = env.world.client, env.world.scene.object_body
    depth = 4 * PENETRATION_LIMIT
    client.resetBasePositionAndOrientation(cube, [0.45, 0.3, 0.015 - depth], [0, 0, 0, 1])  # into the table top
    client.stepSimulation()  # one physics substep: the contact is found, not yet resolved
    fault = detect_fault(env.world)
    assert f"penetration {1e3 * depth:.1f} mm between body {env.world.table}" in fault


def test_non_finite_state_is_a_fault(env):
    client, cube = env.world.client, env.world.scene.object_body
    client.resetBaseVelocity(cube, [np.nan, 0, 0], [0, 0, 0])
    _, _, _, truncated, info = env.step(np.zeros(7))
    assert f"non-finite state of body {cube}" in info["sim_fault"] and truncated
