"""Screwing tasks: threads that follow the angle, stiction that holds it, regrasping experts."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.data.experts import screwing as experts
from cw_server.data.experts.base import NoisyExpert
from cw_server.data.experts.registry import make_expert
from cw_server.sim.physics import PhysicsConfig
from cw_server.tasks.registry import make_task
from cw_server.tasks.screwing import PART_LINK, THREAD_TOLERANCE
from tests.conftest import replay

TASKS = ("screwing_bulb", "screwing_nut", "screwing_valve")
SEED = 0
REPLAY_STEPS = 4
TOUCH_FORCE = 0.5  # N of solver normal force for a gel pad to count as touching
V1_GRIPPER = PhysicsConfig(finger_gear_force=100.0)  # the finger coupling before issue 9


@pytest.fixture(scope="module")
def demonstrations():
    """One noisy expert demonstration per task (seeded), with the per-step readings the
    tests below check and a mid-twist state to restore."""
    results = {}
    for task_id in TASKS:
        env = make_env(task_id, seed=SEED)
        try:
            env.reset()
            world, task, scene = env.world, env.task, env.scene
            expert = make_expert(task)
            noisy = NoisyExpert(expert, scale=0.1)
            noisy.reset(world, np.random.default_rng(SEED))
            record = {"angle": [], "slide": [], "phase": [], "actions": [], "snapshot": None}
            for _ in range(task.spec.max_episode_steps):
                action = noisy.act(world)
                if (record["snapshot"] is None and expert.phase == experts.TWIST
                        and abs(scene.progress()) > 0.1):
                    record["snapshot"] = (env.get_state(), len(record["actions"]))
                record["phase"].append(expert.phase)
                record["actions"].append(action)
                env.step(action)
                record["angle"].append(scene.angle())
                record["slide"].append(scene.slide())
                if scene.completed(world):
                    break
            record["completed"] = scene.completed(world)
            results[task_id] = {k: (np.array(v) if k in ("angle", "slide", "phase", "actions") else v)
                                for k, v in record.items()}
        finally:
            env.close()
    return results


@pytest.mark.parametrize("task_id", TASKS)
def test_builds_resets_and_starts_incomplete(task_id):
    env = make_env(task_id, seed=SEED)
    try:
        env.reset()
        world, task, scene = env.world, env.task, env.scene
        assert task.spec.category == "screwing" and task.spec.action_dim == 7
        assert env.action_space.shape == (7,)
        assert not scene.completed(world)
        assert scene.angle() == pytest.approx(0.0, abs=1e-6)
        # the object pose is the turning part (a link), the hand starts open above it
        part = np.array(world.client.getLinkState(scene.body, PART_LINK)[0])
        np.testing.assert_allclose(world.object_pose()[:3], part)
        assert world.controller.gripper_command == -1.0
        assert world.ee_pose()[2] > part[2]
        assert len(env.get_state().task_state) == 5
    finally:
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_expert_completes(demonstrations, task_id):
    record = demonstrations[task_id]
    assert record["completed"], f"{task_id}: angle {np.degrees(record['angle'][-1]):.0f} deg"
    steps = len(record["actions"])
    assert 100 < steps < make_task(task_id).spec.max_episode_steps
    if task_id != "screwing_valve":  # the wrist's travel forces release-and-regrasp cycles
        grasps = np.sum(np.diff((record["phase"] == experts.CLOSE).astype(int)) == 1) + 1
        assert grasps >= 4


@pytest.mark.parametrize("task_id", ("screwing_bulb", "screwing_nut"))
def test_the_part_advances_along_its_thread(demonstrations, task_id):
    task = make_task(task_id)
    record = demonstrations[task_id]
    expected = task.mechanics.pitch * record["angle"] / (2 * np.pi)
    np.testing.assert_allclose(record["slide"], expected, atol=THREAD_TOLERANCE)
    assert record["slide"][-1] > 1.4 * task.mechanics.pitch  # well over a turn's worth of descent


@pytest.mark.parametrize("task_id", ("screwing_bulb", "screwing_nut"))
def test_a_released_part_keeps_its_angle(demonstrations, task_id):
    """While the open hand twists back, stiction holds the part where it was left."""
    record = demonstrations[task_id]
    untwisting = np.flatnonzero(record["phase"] == experts.UNTWIST)
    assert len(untwisting) > 50
    drift = np.abs(record["angle"][untwisting] - record["angle"][untwisting - 1])
    assert drift.max() < np.deg2rad(0.2)


def first_twist_pad_forces(task_id: str, physics: PhysicsConfig) -> np.ndarray:
    """Solver normal force on each pad after every step of the noisy expert's first twist
    (the demonstrations' noise: a millimetre of hand jitter per step)."""
    env = make_env(task_id, seed=SEED, physics=physics)
    try:
        env.reset()
        expert = make_expert(env.task)
        noisy = NoisyExpert(expert, scale=0.1)
        noisy.reset(env.world, np.random.default_rng(SEED))
        forces = []
        for _ in range(env.task.spec.max_episode_steps):
            action = noisy.act(env.world)
            phase = expert.phase
            if phase > experts.TWIST:
                break
            env.step(action)
            if phase == experts.TWIST:
                forces.append(env.world.pad_forces.copy())
        return np.array(forces)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ("screwing_nut", "screwing_bulb"))
def test_both_pads_hold_the_part_while_it_is_twisted(task_id):
    """A grasp, not a push: each finger closes onto its flat although the part cannot move
    sideways; with the v1 coupling (stronger than the finger motors) the same hand jitter
    left one pad pressing with both motors' force and the other off the part."""
    forces = first_twist_pad_forces(task_id, PhysicsConfig())
    assert len(forces) > 30
    assert np.mean(np.all(forces > TOUCH_FORCE, axis=1)) >= 0.9
    assert forces.sum(axis=1).min() > 60.0  # both finger motors' 40 N go into the part
    v1 = first_twist_pad_forces(task_id, V1_GRIPPER)
    assert np.mean(np.all(v1 > TOUCH_FORCE, axis=1)) < 0.7


@pytest.mark.parametrize("task_id", TASKS)
def test_friction_torque_holds_and_breaks_away(task_id):
    env = make_env(task_id, seed=SEED)
    try:
        env.reset()
        world, task, scene = env.world, env.task, env.scene
        client, friction = world.client, task.mechanics.friction_torque
        sense = 1.0 if task.mechanics.target_angle > 0 else -1.0

        def twist(torque: float, substeps: int) -> float:
            start = scene.angle()
            for _ in range(substeps):  # torque about the joint axis (-z)
                client.applyExternalTorque(scene.body, PART_LINK, [0.0, 0.0, -sense * torque], client.WORLD_FRAME)
                client.stepSimulation()
            return (scene.angle() - start) * sense

        assert abs(twist(0.8 * friction, 96)) < 1e-6  # below the stiction: it stays put
        assert twist(1.5 * friction, 1) > 0.0  # above it: it turns
    finally:
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_a_restored_mid_twist_state_replays_bit_identically(demonstrations, task_id):
    record = demonstrations[task_id]
    state, index = record["snapshot"]
    actions = record["actions"][index:index + REPLAY_STEPS]
    env = make_env(task_id, seed=SEED)
    try:
        first, _ = replay(env, state, actions)
        env.reset(seed=5)  # an unrelated episode in between must not leak in
        env.step(np.r_[np.zeros(6), 1.0])
        second, _ = replay(env, state, actions)
        np.testing.assert_array_equal(first, second)
        turned = env.get_state().task_state[2] - state.task_state[2]  # joint angle, in the state
        assert abs(turned) > np.deg2rad(2.0), "the replay must turn the part"
        env.reset(options={"state": state})
        np.testing.assert_array_equal(env.get_state().task_state, state.task_state)
    finally:
        env.close()
