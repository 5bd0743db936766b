"""Disassembly: randomised resets, expert completion, distinct release behaviour, restorable fits."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data.experts.disassembly import DisassemblyExpert
from cw_server.data.experts.registry import make_expert
from cw_server.data.rollout import run_expert_episode

TASKS = ("disassembly_barbed_spike", "disassembly_barbed_flat", "disassembly_lidded_loose")
SPIKE, FLAT, LID = TASKS
NOMINAL = np.array([0.5, 0.0])
PROFILE_PULL = 0.1  # action units (1 mm per step): the same steady pull for every task


def upward_pull(env) -> float:
    """Vertical force (N, up positive) that the fingers' contacts exert on the part, from the
    contact solver's normal and friction forces."""
    client, robot, part = env.world.client, env.world.robot, env.task.part
    force = 0.0
    for cp in client.getContactPoints(robot.body, part):
        # getContactPoints(A, B): the normal points from B to A; these are forces on A.
        force -= -cp[9] * cp[7][2] - cp[10] * cp[11][2] - cp[12] * cp[13][2]
    return force


@pytest.fixture(scope="module")
def pull_profiles():
    """Per task: a clean expert pulling at the same 1 mm per step, recorded from the first
    pull step until the part is 6 mm past the engagement length."""
    profiles = {}
    for task_id in TASKS:
        env = make_env(task_id, seed=0)
        env.reset(seed=5)
        task = env.task
        base = make_expert(task)
        expert = DisassemblyExpert(task, dataclasses.replace(base.speeds, pull=PROFILE_PULL))
        expert.reset(env.world, np.random.default_rng(0))
        record = {"lift": [], "pull": [], "engaged": [], "states": [], "actions": []}
        for _ in range(task.spec.max_episode_steps):
            state = env.get_state()
            action = expert.act(env.world)
            env.step(action)
            if expert.phase in ("pull", "lift"):
                record["states"].append(state)  # the state this action was taken from
                record["actions"].append(action)
                record["lift"].append(task.lift())
                record["pull"].append(upward_pull(env))
                record["engaged"].append(task.engaged)
            if task.lift() > task.mechanics.engagement_length + 0.006:
                break
        profiles[task_id] = {k: (v if k == "states" else np.array(v)) for k, v in record.items()}
        profiles[task_id]["env"] = env
    yield profiles
    for profile in profiles.values():
        profile["env"].close()


@pytest.mark.parametrize("task_id", TASKS)
def test_reset_randomises_the_socket_and_starts_seated_and_open(task_id):
    env = make_env(task_id, seed=0)
    try:
        assert env.task.spec.category == "disassembly" and env.action_space.shape == (7,)
        sockets = []
        for seed in range(4):
            env.reset(seed=seed)
            task, world = env.task, env.world
            socket, part = task.socket_position(), task.part_position()
            sockets.append(socket[:2])
            assert np.all(np.abs(socket[:2] - NOMINAL) <= 0.05)
            np.testing.assert_allclose(part[:2], socket[:2], atol=2e-4)
            assert abs(task.lift()) < 2e-4
            assert task.engaged and not task.completed(world)
            assert world.controller.gripper_command == -1.0
            assert world.robot.finger_positions().min() > 0.035  # open
            ee = world.ee_pose()[:3]
            assert 0.03 < ee[2] - (part[2] + task.geometry.grasp_height) < 0.05  # 3-5 cm above
        spread = np.ptp(np.array(sockets), axis=0)
        assert np.all(spread > 0.01), "different seeds must place the socket differently"
    finally:
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_noisy_expert_removes_the_part(task_id):
    env = make_env(task_id, seed=0)
    try:
        for seed in (0, 1):
            episode = run_expert_episode(env, seed, 0.1, env.task.spec.max_episode_steps)
            assert episode.completed, f"seed {seed}: not removed in {episode.steps} steps"
            assert not env.task.engaged
            socket_top = env.task.socket_position()[2] + env.task.geometry.socket_top
            assert env.task.part_position()[2] - socket_top >= 0.02
            # Held in the hand by friction, not left behind.
            grasp = env.task.part_position() + [0, 0, env.task.geometry.grasp_height]
            assert np.linalg.norm(grasp - env.world.ee_pose()[:3]) < 0.01
    finally:
        env.close()


def _resisted_span(profile) -> float:
    """Lift range (m) over which the pull exceeded half of its peak."""
    lift, pull = profile["lift"], profile["pull"]
    strong = pull > 0.5 * pull.max()
    return float(lift[strong].max() - lift[strong].min())


def test_release_behaviour_differs_as_designed(pull_profiles):
    peak = {task_id: pull_profiles[task_id]["pull"].max() for task_id in TASKS}
    # Peak pull measured at the fingers: spike > flat > lid, all above the parts' weights
    # (< 0.8 N) and below what the friction grasp holds.
    assert peak[SPIKE] > 1.5 * peak[FLAT] > 1.5 * 1.5 * peak[LID]
    assert peak[LID] > 2.0 and peak[SPIKE] < 40.0
    # The flat barb resists over a long displacement, the spike over a short one.
    span = {task_id: _resisted_span(pull_profiles[task_id]) for task_id in TASKS}
    assert span[FLAT] > 0.01 and span[SPIKE] < 0.005 and span[FLAT] > 3 * span[SPIKE]
    for task_id in TASKS:
        profile = pull_profiles[task_id]
        released = ~profile["engaged"]
        assert released.any() and profile["engaged"].any()
        # Once released the part is free: the fingers carry little more than its weight.
        after = profile["pull"][released & (profile["lift"] > profile["lift"][released].min() + 0.002)]
        weight = profile["env"].task.geometry.part_mass * 9.81
        assert abs(after.mean()) < weight + 0.5, task_id


def _replay(env, state, actions):
    env.reset(options={"state": state})
    np.testing.assert_array_equal(env.get_state().task_state, state.task_state)
    vectors, engaged = [], []
    for action in actions:
        env.step(action)
        vectors.append(env.get_state().to_vector())
        engaged.append(env.task.engaged)
    return np.array(vectors), engaged


@pytest.mark.parametrize("task_id", TASKS)
def test_a_restored_mid_release_state_replays_bit_identically(pull_profiles, task_id):
    profile = pull_profiles[task_id]
    env, engagement = profile["env"], profile["env"].task.mechanics.engagement_length
    # The first recorded state in which the part has started to come out but is still held.
    lifts = np.array([s.object_pose[2] for s in profile["states"]]) - profile["states"][0].object_pose[2]
    index = int(np.argmax((lifts > 0.001) & (lifts < engagement - 0.001)))
    assert lifts[index] > 0.001
    state, actions = profile["states"][index], profile["actions"][index:index + 4]
    assert state.task_state[0] == 1.0  # engaged
    first, engaged = _replay(env, state, actions)
    env.reset(seed=3)  # an unrelated episode in between must not leak into the replay
    env.step(np.r_[np.zeros(6), 1.0])
    second, _ = _replay(env, state, actions)
    np.testing.assert_array_equal(first, second)
    assert np.abs(np.diff(first, axis=0)).max() > 1e-4, "the replay must actually move"
    if task_id == FLAT:  # the anchor ratchets up with the part
        assert env.get_state().task_state[1] > state.task_state[1]
    if task_id == SPIKE:  # the spike lets go within these steps, and stays released on restore
        assert engaged[0] and not engaged[-1]
        released = env.get_state()
        env.reset(options={"state": released})
        assert not env.task.engaged
