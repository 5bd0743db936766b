"""Disassembly: randomised resets, expert completion, the fits' friction along the socket
axis (profile, no spring-back, release, sideways), restorable fits."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data import fit_probes
from cw_server.data.demonstration import run_expert_episode
from tests.conftest import replay

TASKS = ("disassembly_barbed_spike", "disassembly_barbed_flat", "disassembly_lidded_loose")
SPIKE, FLAT, LID = TASKS
NOMINAL = np.array([0.5, 0.0])
PROFILE_PULL = 0.1  # action units (1 mm per step): the same steady pull for every task
PROFILE_SEED = 5
# Play across the socket axis (y) per side, from the geometry: barb 9 mm in an 11 mm hole,
# barb 4 mm in a 6 mm slot, skirt 56 mm in a 60 mm opening.
CLEARANCE = {SPIKE: 0.001, FLAT: 0.001, LID: 0.002}


@pytest.fixture(scope="module")
def pull_profiles():
    """Per task: the clean expert pulling at 1 mm per step, sampled after every substep
    from the first pull step until the part is 6 mm past the engagement length."""
    profiles = {}
    for task_id in TASKS:
        env = make_env(task_id, seed=0)
        profiles[task_id] = (env, fit_probes.record_pull(env, PROFILE_SEED, PROFILE_PULL))
    yield profiles
    for env, _ in profiles.values():
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_reset_randomises_the_socket_and_starts_seated_and_open(task_id):
    env = make_env(task_id, seed=0)
    try:
        assert env.task.spec.category == "disassembly" and env.action_space.shape == (7,)
        sockets = []
        for seed in range(4):
            env.reset(seed=seed)
            task, scene, world = env.task, env.scene, env.world
            socket, part = scene.socket_position(), scene.part_position()
            sockets.append(socket[:2])
            assert np.all(np.abs(socket[:2] - NOMINAL) <= 0.05)
            np.testing.assert_allclose(part[:2], socket[:2], atol=2e-4)
            assert abs(scene.lift()) < 2e-4
            assert scene.engaged and not scene.completed(world)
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
            assert not env.scene.engaged
            socket_top = env.scene.socket_position()[2] + env.task.geometry.socket_top
            assert env.scene.part_position()[2] - socket_top >= 0.02
            # Held in the hand by friction, not left behind.
            grasp = env.scene.part_position() + [0, 0, env.task.geometry.grasp_height]
            assert np.linalg.norm(grasp - env.world.ee_pose()[:3]) < 0.01
    finally:
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_the_pull_along_the_axis_follows_the_documented_profile(pull_profiles, task_id):
    env, record = pull_profiles[task_id]
    mechanics = env.task.mechanics
    # The force it took to move the part through each sixth of the engagement (the fingers'
    # pull less what accelerated the part) is the fit's force there plus the weight; the
    # last sixth holds the release ramp, which a 1 mm/step pull samples too coarsely.
    edges = np.linspace(0.0, mechanics.engagement_length, 7)
    documented = np.array([max(mechanics.holding_force(lo), mechanics.holding_force(hi))
                           for lo, hi in zip(edges[:-1], edges[1:], strict=True)]) + record.weight
    # Peaks overshoot the limit where the pull sticks and slips: the flat barb's long sliding
    # fit measured up to 1.25x in one sixth (the fingers' grip holds, then the part breaks
    # away and has to be caught), the spike and the lid at most 1.04x.
    ratio = fit_probes.profile_peaks(record, edges) / documented
    assert np.all((ratio[:-1] > 0.85) & (ratio[:-1] < 1.3)), ratio
    peak = record.holding[record.engaged].max() / (mechanics.peak_force + record.weight)
    assert 0.9 < peak < 1.3, peak
    # Released, the part is free: the fingers carry its weight and nothing else (which
    # also checks the sign convention of the contacts' friction forces).
    released = record.pull[record.lift > mechanics.engagement_length + 0.001]
    assert released.size > 50 and abs(released.mean() - record.weight) < 0.2


def test_release_behaviour_differs_as_designed(pull_profiles):
    peak = {task_id: pull_profiles[task_id][1].holding.max() for task_id in TASKS}
    assert peak[SPIKE] > 1.5 * peak[FLAT] > 1.5 * 1.5 * peak[LID]
    assert peak[LID] > 3.0 and peak[SPIKE] < 30.0  # above the parts' weights, within the grasp
    span = {task_id: fit_probes.resisted_span(pull_profiles[task_id][1]) for task_id in TASKS}
    assert span[FLAT] > 0.013 and span[SPIKE] < 0.003 and span[LID] < 0.004


@pytest.mark.parametrize("task_id", TASKS)
def test_a_part_let_go_mid_pull_stays_where_it_is(pull_profiles, task_id):
    env, record = pull_profiles[task_id]
    state = record.state_at(0.6 * env.task.mechanics.engagement_length)
    moved_back = fit_probes.spring_back(env, state)
    assert abs(moved_back) < 5e-5, f"moved back {moved_back * 1e3:.3f} mm after letting go"
    assert env.scene.engaged


@pytest.mark.parametrize("task_id", TASKS)
def test_a_released_part_never_returns_into_the_fit(pull_profiles, task_id):
    env, record = pull_profiles[task_id]
    length = env.task.mechanics.engagement_length
    state = record.state_at(length + 0.003)
    env.reset(options={"state": state})
    assert not env.scene.engaged and env.scene.lift() > length
    # Let go: nothing holds it, so it drops back into its socket and sits there loose.
    for _ in range(10):
        env.step(fit_probes.HOLD_OPEN)
        assert not env.scene.engaged
    assert env.scene.lift() < 0.0005
    env.reset(options={"state": env.get_state()})
    assert not env.scene.engaged


@pytest.mark.parametrize("task_id", TASKS)
def test_sideways_only_the_walls_resist(task_id):
    env = make_env(task_id, seed=0)
    try:
        # Across the axis the fit adds nothing: the seated part slides under a push far below
        # its holding force (at most the seat's Coulomb friction), until the walls stop it.
        forces = np.array([0.05, 0.1, 0.2, 0.5, 1.0, 2.0])
        breakaway = fit_probes.sideways_breakaway(env, PROFILE_SEED, forces)
        assert breakaway <= fit_probes.seat_friction(env) + 0.1
        travel = fit_probes.sideways_travel(env, PROFILE_SEED, 5.0)
        assert 0.5 * CLEARANCE[task_id] < travel < CLEARANCE[task_id] + 5e-5
    finally:
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_a_restored_mid_release_state_replays_bit_identically(task_id):
    env = make_env(task_id, seed=0)
    try:
        episode = run_expert_episode(env, PROFILE_SEED, 0.0, env.task.spec.max_episode_steps)
        length = env.task.mechanics.engagement_length
        # The first state in which the part has started to come out but is still held.
        lifts = np.array([state.task_state[1] for state in episode.states])  # the axial joint
        index = int(np.argmax((lifts > 0.001) & (lifts < length - 0.001)))
        assert lifts[index] > 0.001
        state, actions = episode.states[index], episode.actions[index:index + 4]
        assert state.task_state[0] == 1.0  # engaged
        env.reset(options={"state": state})
        np.testing.assert_array_equal(env.get_state().task_state, state.task_state)
        first, engaged = replay(env, state, actions, probe=lambda env, obs: env.scene.engaged)
        env.reset(seed=3)  # an unrelated episode in between must not leak into the replay
        env.step(np.r_[np.zeros(6), 1.0])
        second, _ = replay(env, state, actions)
        np.testing.assert_array_equal(first, second)
        assert np.abs(np.diff(first, axis=0)).max() > 1e-4, "the replay must actually move"
        if task_id == SPIKE:  # the spike lets go within these steps, and stays released on restore
            assert engaged[0] and not engaged[-1]
            released = env.get_state()
            env.reset(options={"state": released})
            assert not env.scene.engaged
    finally:
        env.close()
