"""Poses of bodies and links as 7-vectors (xyz + xyzw) and the transforms between frames.

The two poses a link has, each defined once for the whole simulator: `frame_pose`, its
inertial frame (what `getLinkState` reports first and what collision-shape offsets are
relative to; the base's is `getBasePositionAndOrientation`), used for the task bodies and
every observation of them; and `link_frame_pose`, the URDF link frame, which is what
inverse kinematics solves for, used for the robot's end effector and hand (`Robot`). Link
poses are always computed by forward kinematics from the current joint positions: without
it PyBullet returns the transform cached during the last physics step (measured 10 um off
for a moving finger), and that cache is also refreshed as a side effect of any other FK
call, so readings would depend on call order.
"""
from __future__ import annotations

import numpy as np
from pybullet_utils.bullet_client import BulletClient

BASE = -1


def frame_pose(client: BulletClient, body: int, link: int = BASE) -> np.ndarray:
    if link == BASE:
        position, orientation = client.getBasePositionAndOrientation(body)
    else:
        position, orientation = client.getLinkState(body, link, computeForwardKinematics=True)[:2]
    return np.concatenate([position, orientation]).astype(float)


def link_frame_pose(client: BulletClient, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    """LINK's URDF link frame (the frame IK targets): world position and xyzw quaternion."""
    state = client.getLinkState(body, link, computeForwardKinematics=True)
    return np.array(state[4]), np.array(state[5])


def rotation_matrix(pose: np.ndarray) -> np.ndarray:
    """3x3 rotation of a 7-vector pose's xyzw quaternion."""
    x, y, z, w = pose[3:7]
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def to_frame(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points (N, 3) expressed in the frame `pose`."""
    return (points - pose[:3]) @ rotation_matrix(pose)


def from_frame(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) given in the frame `pose`, expressed in the world."""
    return points @ rotation_matrix(pose).T + pose[:3]


def rotation_vector(quaternion: np.ndarray) -> np.ndarray:
    """Axis * angle (rad) of an xyzw quaternion, taking the shorter way round."""
    q = quaternion if quaternion[3] >= 0 else -quaternion
    sin_half = np.linalg.norm(q[:3])
    if sin_half < 1e-12:
        return np.zeros(3)
    return q[:3] / sin_half * 2.0 * np.arctan2(sin_half, q[3])
