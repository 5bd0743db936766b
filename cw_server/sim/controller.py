"""Relative Cartesian end-effector control, the ContactWorld action interface.

An action is `[dx, dy, dz, droll, dpitch, dyaw]` in the robot base frame (here the world
frame: the base sits at the origin, unrotated), scaled by 0.01 m and 0.05 rad per unit and
clipped to [-1, 1] (`cw_client.shared.modalities.ACTION_SPEC`); a 7th entry, where present,
commands the gripper from -1 (open) to +1 (closed). The controller keeps a target pose
that each action moves, solves IK once per control step and leaves the joint motors to
track it over the physics substeps.

The target is kept within a leash of the measured pose so that pushing against a jammed
part cannot wind the target up into an unbounded force, and its position within the task's
workspace box (as robosuite and the paper's simulator confine theirs): an action pushing
past a face moves the target along the face and no further, so a planner cannot walk the
hand away from the scene.

A drive carries the target to the joints (`cw_server.sim.drives`): position motors with
the Panda's full torques (the stiff arm), the same with torques bounded for a tool force
limit (benchmark v3's insertion arm), or a task-space impedance that caps the push into a
contact (benchmark v4's insertion arm, `cw_server.sim.impedance`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_client.shared.modalities import ACTION_SPEC
from cw_server.sim.drives import make_drive
from cw_server.sim.physics import PhysicsConfig
from cw_server.sim.robot import FINGER_OPEN, GRIP_FORCE, Panda

TRANSLATION_PER_UNIT = 0.01  # m
ROTATION_PER_UNIT = 0.05  # rad
POSITION_LEASH = 0.02  # m between target and measured end-effector position
ROTATION_LEASH = 0.2  # rad between target and measured orientation


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box (world frame, m) that the commanded end-effector position stays in."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def __post_init__(self) -> None:
        if (len(self.low) != 3 or len(self.high) != 3
                or not all(a < b for a, b in zip(self.low, self.high, strict=True))):
            raise ValueError(f"a workspace needs 3-D low < high corners; got {self.low}, {self.high}")

    def clip(self, position: np.ndarray) -> np.ndarray:
        return np.clip(position, self.low, self.high)

    def contains(self, position: np.ndarray) -> bool:
        return bool(np.all(np.asarray(position) >= self.low) and np.all(np.asarray(position) <= self.high))


class ActionError(ValueError):
    """An action of the wrong shape or with non-finite entries."""


def validate_action(action: object, dim: int) -> np.ndarray:
    """Return the action as float64, clipped to ACTION_SPEC's bounds; raise ActionError if malformed."""
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ActionError(f"action must be numeric, got {type(action).__name__}") from error
    if array.shape != (dim,):
        raise ActionError(f"action must have shape ({dim},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ActionError(f"action must be finite, got {array.tolist()}")
    return ACTION_SPEC.clip(array)


def gripper_opening(command: float) -> float:
    """Finger opening (m per finger) for a gripper command in [-1 (open), +1 (closed)]."""
    return FINGER_OPEN * (1.0 - command) / 2.0


class CartesianController:
    """Moves a target end-effector pose by each action and drives the arm to it."""

    def __init__(self, robot: Panda, physics: PhysicsConfig, workspace: Workspace | None = None,
                 grip_force: float = GRIP_FORCE, force_limit: float | None = None,
                 drive: str = "stiff", held_body: int | None = None) -> None:
        self.robot = robot
        self.workspace = workspace  # None: unconfined (a world without a task)
        self.grip_force = grip_force  # N per finger; a world setting, not part of the state
        self.force_limit = force_limit  # N at the tool; None: the motors' full torques
        self.drive = make_drive(drive, robot, physics, force_limit, held_body)
        self.client: BulletClient = robot.client
        self.gripper_command = -1.0
        self.sync_target_to_robot()

    def sync_target_to_robot(self) -> None:
        """Make the measured pose the target (after a reset or teleport) and hold it."""
        self.target_position, self.target_orientation = self.robot.ee_pose()
        self.drive.hold((self.target_position, self.target_orientation))

    def set_target(self, position: np.ndarray, orientation: np.ndarray, gripper_command: float) -> None:
        """Restore a saved target and re-send the motor commands it implies."""
        self.target_position = np.asarray(position, dtype=float).copy()
        self.target_orientation = np.asarray(orientation, dtype=float).copy()
        self.gripper_command = float(gripper_command)
        self._send(self.target_position, self.target_orientation)

    def apply(self, action: np.ndarray) -> None:
        """Move the target by a validated, clipped action, keep it within the leash and the
        workspace, and command the motors."""
        position, orientation = self.robot.ee_pose()
        start_position, start_orientation = self.target_position, self.target_orientation
        delta_position = action[:3] * TRANSLATION_PER_UNIT
        delta_rotation = self.client.getQuaternionFromEuler((action[3:6] * ROTATION_PER_UNIT).tolist())
        target_position = self.target_position + delta_position
        _, target_orientation = self.client.multiplyTransforms(
            [0, 0, 0], delta_rotation, [0, 0, 0], self.target_orientation.tolist()
        )
        self.target_position = _leash_position(target_position, position)
        if self.workspace is not None:
            self.target_position = self.workspace.clip(self.target_position)
        self.target_orientation = _leash_orientation(np.array(target_orientation), orientation)
        if action.shape[0] == 7:
            self.gripper_command = float(action[6])
        self._send(start_position, start_orientation)

    def before_substep(self) -> None:
        """Per physics substep: whatever the drive does between solver steps."""
        self.drive.before_substep()

    def _send(self, start_position: np.ndarray, start_orientation: np.ndarray) -> None:
        """Command the arm from the pose the last step aimed at to the current target, and the
        gripper."""
        self.drive.command((start_position, start_orientation), (self.target_position, self.target_orientation))
        self.robot.command_gripper(gripper_opening(self.gripper_command), self.grip_force)


def _leash_position(target: np.ndarray, measured: np.ndarray) -> np.ndarray:
    offset = target - measured
    distance = float(np.linalg.norm(offset))
    if distance <= POSITION_LEASH:
        return target
    return measured + offset * (POSITION_LEASH / distance)


def _leash_orientation(target: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Slerp the target back towards the measured orientation if it ran too far ahead."""
    dot = float(np.clip(abs(np.dot(target, measured)), -1.0, 1.0))
    angle = 2.0 * np.arccos(dot)
    if angle <= ROTATION_LEASH:
        return target
    if np.dot(target, measured) < 0:
        target = -target
    fraction = ROTATION_LEASH / angle
    half = angle / 2.0
    blended = (np.sin((1 - fraction) * half) * measured + np.sin(fraction * half) * target) / np.sin(half)
    return blended / np.linalg.norm(blended)
