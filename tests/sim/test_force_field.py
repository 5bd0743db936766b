"""The TacSL force field reports the solver's forces: pad totals, friction limit, symmetry.

The truth is PyBullet's solver, read here directly from its contact points on each gel link
and from the bodies' friction coefficients, independently of the sensor's own path.
"""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.modalities import FINGERS, tactile_force_field_key
from cw_server import make_env
from cw_server.data.experts.registry import make_expert
from cw_server.sim.tactile.force_field import KT, TaxelKinematics, penalty_force_field

FIELDS = tuple(tactile_force_field_key(finger) for finger in FINGERS)
GRIP = 5.0  # N on both pads: the expert has closed its grasp


def _kinematics(penetration, velocity=(0.0, 0.0, 0.0), friction=0.8) -> TaxelKinematics:
    penetration = np.asarray(penetration, dtype=float)
    shape = penetration.shape
    normal = np.broadcast_to([0.0, 0.0, -1.0], shape + (3,))
    return TaxelKinematics(penetration=penetration, normal=normal,
                           relative_velocity=np.broadcast_to(velocity, shape + (3,)),
                           friction=np.full(shape, friction))


def test_the_normal_channel_splits_the_pad_force_in_proportion_to_penetration():
    penetration = np.zeros((10, 14))
    penetration[2:5, 3:9] = 0.001
    penetration[6, 10] = 0.002  # twice as deep: twice the share
    field = penalty_force_field(_kinematics(penetration), 38.0, np.eye(3))
    assert field.dtype == np.float32 and field.shape == (10, 14, 3)
    assert np.isclose(field[..., 0].sum(), 38.0, rtol=1e-6)
    share = 38.0 / (18 * 0.001 + 0.002)
    np.testing.assert_allclose(field[2:5, 3:9, 0], share * 0.001, rtol=1e-6)
    assert np.isclose(field[6, 10, 0], share * 0.002, rtol=1e-6)
    assert not field[penetration == 0].any()


def test_without_pad_force_or_penetration_the_field_is_empty():
    penetration = np.full((10, 14), 0.001)
    moving = (0.05, 0.0, 0.0)
    assert not penalty_force_field(_kinematics(penetration, moving), 0.0, np.eye(3)).any()
    assert not penalty_force_field(_kinematics(np.zeros((10, 14)), moving), 40.0, np.eye(3)).any()


def test_shear_is_k_t_times_slip_until_it_reaches_mu_times_the_taxel_normal():
    penetration = np.full((10, 14), 0.001)
    f_n = 14.0 / 140  # N per taxel
    slow = penalty_force_field(_kinematics(penetration, (0.0001, 0.0, 0.0)), 14.0, np.eye(3))  # 0.1 mm/s
    np.testing.assert_allclose(slow[..., 1], -KT * 0.1, rtol=1e-5)  # against the gel's slide
    fast = penalty_force_field(_kinematics(penetration, (0.0, 0.05, 0.0), friction=0.5), 14.0, np.eye(3))
    np.testing.assert_allclose(fast[..., 2], -0.5 * f_n, rtol=1e-5)
    assert np.isclose(np.abs(fast[..., 2].sum()), 0.5 * 14.0, rtol=1e-5)


def _solver_pad_forces(env) -> np.ndarray:
    world = env.world
    return np.array([sum(c[9] for c in world.client.getContactPoints(bodyA=world.robot.body,
                                                                       linkIndexA=world.robot.fingers[f].gel))
                     for f in FINGERS])


def _grasp(task_id: str) -> tuple[object, dict]:
    """The task's env and observation on the first expert step where both pads grip."""
    env = make_env(task_id, modalities=FIELDS, seed=0)
    env.reset()
    expert = make_expert(env.task)
    expert.reset(env.world, np.random.default_rng(0))
    for _ in range(80):
        obs, *_ = env.step(np.asarray(expert.act(env.world), dtype=np.float32))
        if env.world.pad_forces.min() >= GRIP:
            return env, obs
    env.close()
    raise AssertionError(f"{task_id}: the expert never gripped")


# Plug at reset (93 taxels touched), peg (99), power plug (140), nut (84), sorting block, spike.
GRASPS = ("insertion_usb", "insertion_peg", "insertion_power", "screwing_nut",
          "exploration_sorting_normal", "disassembly_barbed_spike")


@pytest.mark.parametrize("task_id", GRASPS)
def test_the_summed_normal_force_is_the_solver_pad_force(task_id):
    env, obs = _grasp(task_id)
    try:
        truth = _solver_pad_forces(env)
        for finger, key, force in zip(FINGERS, FIELDS, truth, strict=True):
            total = float(obs[key][..., 0].sum())
            assert abs(total - force) <= 0.25 * force, (finger, total, force)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ("insertion_usb", "insertion_peg", "insertion_power", "screwing_nut"))
def test_the_facing_sensors_agree_in_a_symmetric_grasp(task_id):
    env, obs = _grasp(task_id)
    try:
        left, right = (float(obs[key][..., 0].sum()) for key in FIELDS)
        assert abs(left / right - 1.0) <= 0.10, (left, right)
    finally:
        env.close()


def test_a_pinned_plug_pulled_through_the_grasp_shears_at_the_solver_friction_limit():
    env = make_env("insertion_usb", modalities=FIELDS, seed=0)
    env.reset()
    try:
        world, client, plug = env.world, env.world.client, env.scene.plug
        pose = world.object_pose()
        pin = client.createConstraint(plug, -1, -1, -1, client.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                      pose[:3].tolist(), childFrameOrientation=pose[3:].tolist())
        client.changeConstraint(pin, maxForce=1000)
        obs, *_ = env.step(np.array([0, 0, 1.0, 0, 0, 0], dtype=np.float32))  # 1 cm up: the gel slides
        truth = _solver_pad_forces(env)
        for finger, key, force in zip(FINGERS, FIELDS, truth, strict=True):
            gel = client.getDynamicsInfo(world.robot.body, world.robot.fingers[finger].gel)[1]
            mu = gel * client.getDynamicsInfo(plug, -1)[1]  # Bullet's combined friction
            field = obs[key].astype(float)
            taxel_shear = np.linalg.norm(field[..., 1:], axis=-1)
            assert (taxel_shear <= mu * field[..., 0] * (1 + 1e-5) + 1e-7).all(), finger
            net = float(np.linalg.norm(field[..., 1:].sum(axis=(0, 1))))
            assert force > GRIP and 0.9 * mu * force <= net <= mu * force * (1 + 1e-5), (finger, net, mu, force)
    finally:
        env.close()
