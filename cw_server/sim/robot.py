"""The Franka Panda with gear-coupled box fingers and a gel pad on each fingertip.

Link and joint indices are looked up by name from the URDF once, so nothing else in the
code base hard-codes PyBullet indices.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_client.shared.modalities import FINGERS, LEFT, RIGHT
from cw_server.paths import PANDA_URDF, require
from cw_server.sim.frames import link_frame_pose

ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = {LEFT: "panda_finger_joint1", RIGHT: "panda_finger_joint2"}
EE_LINK_NAME = "panda_grasptarget"
HAND_LINK_NAME = "panda_hand"

# Joint torque limits from the Panda datasheet (the URDF's 87/12 Nm); the finger limit is
# what the gripper motor may push with: two fingers at 40 N each give a firm friction grasp.
ARM_FORCES = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
ARM_POSITION_GAIN = 0.3
GRIP_FORCE = 40.0
FINGER_OPEN = 0.04
# The fingertips end 12.5 mm below the grasp target (URDF: 58 mm fingers, grasp target at
# 45.5 mm): anything grasped must extend that far below the grasp point plus a margin, or
# the fingers hit whatever the object is pushed into.
FINGERTIP_BELOW_EE = 0.0125
# Home posture with the hand pointing down; IK for a new pose starts from it.
HOME_ARM = np.array([0.0, -0.35, 0.0, -2.35, 0.0, 2.0, 0.785])


@dataclass(frozen=True)
class FingerLinks:
    """Indices of one finger's links: the finger, its gel pad and the gel camera frame."""

    joint: int
    gel: int
    gel_camera: int


class Panda:
    """Loads the robot and gives named access to its joints and links."""

    def __init__(self, client: BulletClient, gear_force: float,
                 base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.client = client
        self.body = client.loadURDF(
            str(require(PANDA_URDF)), basePosition=base_position, useFixedBase=True,
        )
        joints = {}
        links = {}
        for index in range(client.getNumJoints(self.body)):
            info = client.getJointInfo(self.body, index)
            joints[info[1].decode()] = index
            links[info[12].decode()] = index
        self.arm_joints = [joints[name] for name in ARM_JOINT_NAMES]
        self.fingers = {
            side: FingerLinks(
                joint=joints[FINGER_JOINT_NAMES[side]],
                gel=links[f"panda_{side}finger_gel"],
                gel_camera=links[f"panda_{side}finger_gelcam"],
            )
            for side in FINGERS
        }
        self.finger_joints = [self.fingers[side].joint for side in FINGERS]
        self.ee_link = links[EE_LINK_NAME]
        self.hand_link = links[HAND_LINK_NAME]
        self.movable_joints = [
            i for i in range(client.getNumJoints(self.body))
            if client.getJointInfo(self.body, i)[2] != client.JOINT_FIXED
        ]
        self._couple_fingers(gear_force)
        for link in range(-1, client.getNumJoints(self.body)):
            client.changeDynamics(self.body, link, activationState=client.ACTIVATION_STATE_DISABLE_SLEEPING)
        self.reset_joints(HOME_ARM, FINGER_OPEN)

    def _couple_fingers(self, max_force: float) -> None:
        """Realise the URDF's <mimic> (ignored by PyBullet) as a gear constraint of at most
        `max_force` N (see `PhysicsConfig.finger_gear_force`)."""
        left, right = (self.fingers[side].joint for side in (LEFT, RIGHT))
        self.gear = self.client.createConstraint(
            self.body, left, self.body, right, jointType=self.client.JOINT_GEAR,
            jointAxis=[1, 0, 0], parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0],
        )
        # erp 0.8 measured: at 0.1 the fingers end up 1-2 mm apart in position under a grasp.
        self.client.changeConstraint(self.gear, gearRatio=-1, erp=0.8, maxForce=max_force)

    def reset_joints(self, arm: np.ndarray, finger_opening: float) -> None:
        """Teleport the joints (zero velocity) and hold them there."""
        for joint, q in zip(self.arm_joints, arm, strict=True):
            self.client.resetJointState(self.body, joint, float(q), 0.0)
        for joint in self.finger_joints:
            self.client.resetJointState(self.body, joint, finger_opening, 0.0)
        self.command_arm(np.asarray(arm, dtype=float))
        self.command_gripper(finger_opening)

    def place_hand(self, position: np.ndarray, orientation: np.ndarray, finger_opening: float) -> None:
        """Teleport the arm to an IK solution for the end-effector pose (refined from the home
        posture) and the fingers to `finger_opening`."""
        self.reset_joints(HOME_ARM, finger_opening)
        for _ in range(10):  # IK is iterative from the current joints: re-seed a few times
            self.reset_joints(self.solve_ik(position, orientation), finger_opening)

    def command_arm(self, joint_targets: np.ndarray, torque_limits: np.ndarray = ARM_FORCES) -> None:
        """Drive the arm joints to `joint_targets` with at most `torque_limits` Nm each."""
        self.client.setJointMotorControlArray(
            self.body, self.arm_joints, self.client.POSITION_CONTROL,
            targetPositions=list(map(float, joint_targets)), forces=list(map(float, torque_limits)),
            positionGains=[ARM_POSITION_GAIN] * len(self.arm_joints),
        )

    def command_gripper(self, finger_opening: float, force: float = GRIP_FORCE) -> None:
        """Drive both fingers to `finger_opening` (m per finger) with at most `force` N each."""
        self.client.setJointMotorControlArray(
            self.body, self.finger_joints, self.client.POSITION_CONTROL,
            targetPositions=[finger_opening] * 2, forces=[force] * 2,
            positionGains=[0.02] * 2,
        )

    def arm_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self.client.getJointStates(self.body, self.arm_joints)])

    def finger_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self.client.getJointStates(self.body, self.finger_joints)])

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector (grasp target) link frame: position and xyzw quaternion in the world frame."""
        return link_frame_pose(self.client, self.body, self.ee_link)

    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        """LINK's URDF link frame (`frames.link_frame_pose`)."""
        return link_frame_pose(self.client, self.body, link)

    def solve_ik(self, position: np.ndarray, orientation: np.ndarray) -> np.ndarray:
        """Arm joint angles that put the end effector at the pose, iterated from the current
        joints (so consecutive solutions stay on one branch).

        Null-space IK (PyBullet's rest-pose variant) was measured to leave 1.3 mm of
        position error at the workspace's height; the plain damped solve reaches < 0.001 mm.
        """
        solution = self.client.calculateInverseKinematics(
            self.body, self.ee_link, list(map(float, position)), list(map(float, orientation)),
            maxNumIterations=50, residualThreshold=1e-6,
        )
        return np.array(solution[: len(self.arm_joints)])
