"""The TacSL force field reports the solver's forces: pad totals, friction limit, symmetry.

The truth is PyBullet's solver, read here directly from its contact points on each gel link
and from the bodies' friction coefficients, independently of the sensor's own path.
"""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import FINGERS, tactile_force_field_key
from cw_server.sim.tactile.force_field import KT, PadForces, TaxelKinematics, penalty_force_field, tacsl_shear
from tests.sim.conftest import expert_grasp

FIELDS = tuple(tactile_force_field_key(finger) for finger in FINGERS)


def _kinematics(penetration, velocity=(0.0, 0.0, 0.0), friction=0.8) -> TaxelKinematics:
    penetration = np.asarray(penetration, dtype=float)
    shape = penetration.shape
    normal = np.broadcast_to([0.0, 0.0, -1.0], shape + (3,))
    return TaxelKinematics(penetration=penetration, normal=normal,
                           relative_velocity=np.broadcast_to(velocity, shape + (3,)),
                           friction=np.full(shape, friction))


NO_FRICTION = np.zeros(3)


def test_the_normal_channel_splits_the_pad_force_in_proportion_to_penetration():
    penetration = np.zeros((10, 14))
    penetration[2:5, 3:9] = 0.001
    penetration[6, 10] = 0.002  # twice as deep: twice the share
    field = penalty_force_field(_kinematics(penetration), PadForces(38.0, NO_FRICTION), np.eye(3))
    assert field.dtype == np.float32 and field.shape == (10, 14, 3)
    assert np.isclose(field[..., 0].sum(), 38.0, rtol=1e-6)
    share = 38.0 / (18 * 0.001 + 0.002)
    np.testing.assert_allclose(field[2:5, 3:9, 0], share * 0.001, rtol=1e-6)
    assert np.isclose(field[6, 10, 0], share * 0.002, rtol=1e-6)
    assert not field[penetration == 0].any()


def test_without_pad_force_or_penetration_the_field_is_empty():
    penetration = np.full((10, 14), 0.001)
    moving = (0.05, 0.0, 0.0)
    pushed = PadForces(40.0, np.array([3.0, 0.0, 0.0]))
    assert not penalty_force_field(_kinematics(penetration, moving), PadForces(0.0, NO_FRICTION), np.eye(3)).any()
    assert not penalty_force_field(_kinematics(np.zeros((10, 14)), moving), pushed, np.eye(3)).any()


def test_tacsl_shear_is_k_t_times_slip_until_it_reaches_mu_times_the_taxel_normal():
    penetration = np.full((10, 14), 0.001)
    f_n = np.full((10, 14), 14.0 / 140)  # N per taxel
    slow = tacsl_shear(_kinematics(penetration, (0.0001, 0.0, 0.0)), f_n)  # 0.1 mm/s
    np.testing.assert_allclose(slow[..., 0], -KT * 0.1, rtol=1e-5)  # against the gel's slide
    fast = tacsl_shear(_kinematics(penetration, (0.0, 0.05, 0.0), friction=0.5), f_n)
    np.testing.assert_allclose(fast[..., 1], -0.5 * f_n, rtol=1e-5)


def test_the_shear_sums_to_the_solver_friction_projected_on_the_sensor_plane_by_pressure():
    penetration = np.zeros((10, 14))
    penetration[:, :7] = 0.001
    penetration[:, 7:] = 0.003  # three times the pressure: three times the shear
    rotation = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # sensor x = world z, y = world x
    pad = PadForces(20.0, np.array([1.5, 0.7, -2.0]))  # world y is the sensor normal: dropped
    field = penalty_force_field(_kinematics(penetration), pad, rotation).astype(float)
    np.testing.assert_allclose(field[..., 1:].sum(axis=(0, 1)), [-2.0, 1.5], rtol=1e-5)
    np.testing.assert_allclose(field[:, 7:, 1:], 3 * field[:, :7, 1:], rtol=1e-5)


def test_a_twisting_slip_keeps_tacsls_swirl_around_the_solver_net():
    penetration = np.full((10, 14), 0.001)
    ys, xs = np.meshgrid(np.arange(10) - 4.5, np.arange(14) - 6.5, indexing="ij")
    spin = np.stack([-ys, xs, np.zeros_like(xs)], axis=-1) * 1e-4  # m/s, turning about the normal
    net = np.array([0.0, 1.0, 0.0])
    field = penalty_force_field(_kinematics(penetration, spin, friction=1.0), PadForces(14.0, net),
                                np.eye(3)).astype(float)
    np.testing.assert_allclose(field[..., 1:].sum(axis=(0, 1)), [0.0, 1.0], atol=1e-5)
    swirl = field[..., 1:] - np.array([0.0, 1.0 / 140])
    expected = -KT * spin[..., :2] * 1e3  # TacSL's shear below the cap, against the slip
    np.testing.assert_allclose(swirl, expected, atol=1e-6)


def test_no_taxel_shears_past_the_coulomb_cone():
    penetration = np.full((10, 14), 0.001)
    pad = PadForces(14.0, np.array([12.0, 0.0, 0.0]))  # beyond mu F = 0.5 x 14 N (Bullet's box cone)
    field = penalty_force_field(_kinematics(penetration, friction=0.5), pad, np.eye(3)).astype(float)
    np.testing.assert_allclose(np.linalg.norm(field[..., 1:], axis=-1), 0.5 * field[..., 0], rtol=1e-5)
    assert np.isclose(field[..., 1].sum(), 7.0, rtol=1e-5)


def _solver_pad_forces(env) -> np.ndarray:
    world = env.world
    return np.array([sum(c[9] for c in world.client.getContactPoints(bodyA=world.robot.body,
                                                                       linkIndexA=world.robot.fingers[f].gel))
                     for f in FINGERS])


# Plug at reset (93 taxels touched), peg (99), power plug (140), nut (84), sorting block, spike.
GRASPS = ("insertion_usb", "insertion_peg", "insertion_power", "screwing_nut",
          "exploration_sorting_normal", "disassembly_barbed_spike")


@pytest.mark.parametrize("task_id", GRASPS)
def test_the_summed_normal_force_is_the_solver_pad_force(task_id):
    env, obs = expert_grasp(task_id, FIELDS)
    try:
        truth = _solver_pad_forces(env)
        for finger, key, force in zip(FINGERS, FIELDS, truth, strict=True):
            total = float(obs[key][..., 0].sum())
            assert abs(total - force) <= 0.25 * force, (finger, total, force)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", ("insertion_usb", "insertion_peg", "insertion_power", "screwing_nut"))
def test_the_facing_sensors_agree_in_a_symmetric_grasp(task_id):
    env, obs = expert_grasp(task_id, FIELDS)
    try:
        left, right = (float(obs[key][..., 0].sum()) for key in FIELDS)
        assert abs(left / right - 1.0) <= 0.10, (left, right)
    finally:
        env.close()
