"""Tactile signals respond to real contact: grasp, grip force, and shear direction."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cw_client.shared.modalities import FINGERS, tactile_depth_key, tactile_force_field_key, tactile_rgb_key
from cw_server.env import ContactWorldEnv
from cw_server.sim.frames import frame_pose, rotation_matrix
from cw_server.tasks.insertion import InsertionTask
from cw_server.tasks.registry import make_task
from tests.conftest import TACTILE, hold


def _move_plug_away(env) -> None:
    env.world.client.resetBasePositionAndOrientation(env.scene.plug, [0.2, 0.4, 0.3], [0, 0, 0, 1])


def test_tactile_is_zero_with_nothing_touching_and_nonzero_in_the_grasp(tactile_env):
    obs = hold(tactile_env)
    for finger in FINGERS:
        assert obs[tactile_depth_key(finger)].max() > 2e-4, finger
        assert obs[tactile_force_field_key(finger)][..., 0].sum() > 10.0, finger
    background = tactile_env.suite._sensors["right"].optics.background
    assert np.abs(obs[tactile_rgb_key("right")].astype(int) - background).max() > 20

    _move_plug_away(tactile_env)
    tactile_env.world.controller.gripper_command = -1.0  # let the fingers open too
    tactile_env.world.robot.command_gripper(0.04)
    obs = hold(tactile_env, 2)
    for finger in FINGERS:
        assert not obs[tactile_depth_key(finger)].any(), finger
        assert not obs[tactile_force_field_key(finger)].any(), finger
        np.testing.assert_array_equal(obs[tactile_rgb_key(finger)], background)


def test_geometry_inside_the_gel_without_solver_contact_reads_as_untouched(tactile_env):
    env, client = tactile_env, tactile_env.world.client
    grasped = env.world.object_pose()
    _move_plug_away(env)
    hold(env)  # the fingers close on nothing: the solver reports no pad force
    assert not env.world.pad_forces.any()
    client.resetBasePositionAndOrientation(env.scene.plug, grasped[:3].tolist(), grasped[3:].tolist())
    robot = env.world.robot
    for finger in FINGERS:  # the plug now reaches into both gels, but no solver step has run
        closest = client.getClosestPoints(robot.body, env.scene.plug, 0.0, linkIndexA=robot.fingers[finger].gel)
        assert min(c[8] for c in closest) < -1e-4, finger
    obs = env.suite.observe(env.world)
    background = env.suite._sensors["right"].optics.background
    for finger in FINGERS:
        assert not obs[tactile_force_field_key(finger)].any(), finger
        assert not obs[tactile_depth_key(finger)].any(), finger
        np.testing.assert_array_equal(obs[tactile_rgb_key(finger)], background)


def _normal_sum(env, grip_force: float) -> float:
    env.world.controller.grip_force = grip_force
    obs = hold(env, 3)
    return float(obs[tactile_force_field_key("right")][..., 0].sum())


def test_normal_force_rises_with_a_harder_grip(tactile_env):
    soft = _normal_sum(tactile_env, 15.0)
    firm = _normal_sum(tactile_env, 40.0)
    hard = _normal_sum(tactile_env, 80.0)
    assert soft < firm < hard


def _world_shear(env, obs) -> np.ndarray:
    """(3,) both pads' total shear, rotated from each sensor frame to the world: the force the
    plug exerts on the two gels along them."""
    world = env.world
    total = np.zeros(3)
    for finger in FINGERS:
        rotation = rotation_matrix(frame_pose(world.client, world.robot.body, world.robot.fingers[finger].gel_camera))
        total += rotation[:, :2] @ obs[tactile_force_field_key(finger)][..., 1:].astype(float).sum(axis=(0, 1))
    return total


@pytest.fixture
def upright_plug_env():
    """USB insertion with the plug held straight, so that a push lands flat."""
    base = make_task("insertion_usb")
    task = InsertionTask(base.spec, base.geometry, replace(base.randomisation, plug_rotation_deg=0.0))
    env = ContactWorldEnv(task, TACTILE, seed=0)
    env.reset()
    yield env
    env.close()


# Net shear that counts as "the gels are being dragged": a quarter of the friction limit of a
# 2 x 40 N grasp (mu 0.5 x 80 N = 40 N; the field's shear never exceeds mu x the pad force).
SHEAR_SEEN = 8.0  # N


def test_pushing_onto_the_socket_top_drags_the_gels_up_and_pulling_the_stuck_plug_drags_them_down(upright_plug_env):
    env, client = upright_plug_env, upright_plug_env.world.client
    plug, geometry = env.world.object_pose(), env.task.geometry
    # Put the socket so that the plug tip lands on the flat top beside the hole's lead-in.
    beside = geometry.hole[1] / 2 + geometry.chamfer + geometry.tip_size[1] / 2
    client.resetBasePositionAndOrientation(env.scene.socket, [plug[0], plug[1] + beside, 0.0], [0, 0, 0, 1])
    down, up = np.array([0, 0, -1.0, 0, 0, 0]), np.array([0, 0, 1.0, 0, 0, 0])
    landed = False
    for _ in range(8):
        obs, *_ = env.step(down)
        if landed:
            break  # one more step pushing on the top: the landing's impact has passed
        landed = abs(_world_shear(env, obs)[2]) > SHEAR_SEEN
    assert landed, "no shear while pushing the plug onto the socket top"
    push = _world_shear(env, obs)
    # The socket pushes the plug up into the hand: the plug drags both gels up, mostly
    # vertically (the landing also tips the plug in the grasp, which shears sideways).
    assert push[2] > SHEAR_SEEN and push[2] > 1.5 * np.linalg.norm(push[:2]), push

    # Pin the plug where it stands (stuck on the socket) and pull the hand the other way.
    pose = env.world.object_pose()
    pin = client.createConstraint(env.scene.plug, -1, -1, -1, client.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                  pose[:3].tolist(), childFrameOrientation=pose[3:].tolist())
    client.changeConstraint(pin, maxForce=1000)
    # End the push first. Pushing into the top left the controller's target up to its leash
    # (2 cm) below the hand, and the field is read with the hand at rest at the end of a
    # step, where a force-capped arm (insertion's impedance drive) pushes towards its target
    # and nothing else: after the push, 'up' actions whose target is still below the hand
    # end with the arm pushing down (25 N) and static friction holding the gels up (+22 N,
    # the arm's own equation of motion agrees; benchmarks/RESULTS.md, "Tactile shear v4").
    # With the target back on the hand, each 'up' puts it above the hand: a pull.
    env.world.controller.sync_target_to_robot()
    pulls = []
    for _ in range(2):  # by the end of the second the gels have slid off the plug's top (0 N)
        obs, *_ = env.step(up)
        pulls.append(_world_shear(env, obs)[2])
    # Pulled up against the stuck plug (sliding, or held by static friction against the
    # arm's pull): the plug holds the gels back, dragged down.
    assert min(pulls) < -SHEAR_SEEN, pulls
