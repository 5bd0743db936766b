"""The paper's criterion: 1 cm and 15 degrees, on both the object and the end effector."""
from __future__ import annotations

import numpy as np
import pybullet

from cw_server import success
from cw_server.tasks.success import PoseErrors, orientation_error_deg, pose_errors

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _info(object_position, object_orientation=IDENTITY, ee_position=(0.5, 0.0, 0.2), ee_orientation=IDENTITY):
    return {"object_pose": np.r_[object_position, object_orientation], "ee_pose": np.r_[ee_position, ee_orientation]}


def _about_z(degrees: float) -> np.ndarray:
    return np.array(pybullet.getQuaternionFromEuler([0, 0, np.deg2rad(degrees)]))


GOAL = _info((0.5, 0.0, 0.05))


def test_identical_and_nearby_poses_succeed():
    assert success(GOAL, GOAL)
    assert success(_info((0.5, 0.009, 0.05), _about_z(14.0)), GOAL)


def test_object_moved_two_centimetres_fails():
    assert not success(_info((0.5, 0.02, 0.05)), GOAL)


def test_object_rotated_twenty_degrees_fails():
    assert not success(_info((0.5, 0.0, 0.05), _about_z(20.0)), GOAL)


def test_end_effector_off_fails_even_with_the_object_in_place():
    assert not success(_info((0.5, 0.0, 0.05), ee_position=(0.5, 0.0, 0.22)), GOAL)
    assert not success(_info((0.5, 0.0, 0.05), ee_orientation=_about_z(20.0)), GOAL)


def test_orientation_error_is_sign_invariant_and_in_degrees():
    q = _about_z(30.0)
    assert np.isclose(orientation_error_deg(q, IDENTITY), 30.0)
    assert np.isclose(orientation_error_deg(-q, IDENTITY), 30.0)
    errors = pose_errors(_info((0.5, 0.0, 0.06)), GOAL)
    assert np.isclose(errors.object_position, 0.01)


def test_a_pair_is_hard_when_any_initial_error_exceeds_twice_its_tolerance():
    def hard(object_position=(0.5, 0.0, 0.05), object_orientation=IDENTITY, ee_position=(0.5, 0.0, 0.2),
             ee_orientation=IDENTITY) -> bool:
        return pose_errors(_info(object_position, object_orientation, ee_position, ee_orientation), GOAL).hard

    assert not hard() and not hard(object_position=(0.5, 0.019, 0.05)) and not hard(ee_orientation=_about_z(29.0))
    assert hard(object_position=(0.5, 0.021, 0.05))
    assert hard(ee_position=(0.5, -0.021, 0.2))
    assert hard(object_orientation=_about_z(31.0))
    assert hard(ee_orientation=_about_z(-31.0))
    errors = pose_errors(_info((0.5, 0.03, 0.05), _about_z(40.0)), GOAL)
    assert PoseErrors.from_dict(errors.as_dict()) == errors
