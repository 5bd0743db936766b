"""A force-limited arm: joint torques bounded so that the tool pushes with at most a set force.

PyBullet's position motors are stiff constraints: whatever the gains, a motor reaches its
target with up to its full torque (the Panda's 87/12 Nm), so a hand driven onto a jammed
part pushes with well over 100 N at the tool. A plug held by a 2 x 40 N friction grasp
then slides up through the pads and the walls turn it upright, or it is forced in, and a
misaligned plug seats (benchmarks/RESULTS.md, "Insertion jamming v3"). A real arm inserts
under torque control with a bounded contact force (the Franka's impedance controller and
its contact thresholds); this module gives the simulated one the same bound.

Two parts, used together:
  * gravity compensation: each physics substep an upward force of m g at every robot
    link's centre of mass, so the motors need no torque to hold the arm up (the Franka's
    controller adds the gravity torques itself);
  * torque limits: each control step, joint i may exert at most
    `tool_force * |J_i| + TORQUE_FLOOR`, where J_i is the i-th column of the tool
    point's linear Jacobian. A tool force F loads joint i with J_i . F <= |J_i| |F|, so
    no joint saturates below `tool_force` in any direction, and a push harder than that
    saturates the joints that carry it: the hand stops instead of pushing harder.
The bound is per joint, not an exact Cartesian cap: a push along a direction that loads
no joint fully can exceed `tool_force` somewhat (measured on insertion, tests/sim).
"""
from __future__ import annotations

import numpy as np

from cw_server.sim.robot import ARM_FORCES, Panda

TORQUE_FLOOR = 0.5  # Nm every joint may use on top of its share of the tool force (joint friction, inertia)


def joint_torque_limits(robot: Panda, tool_force: float) -> np.ndarray:
    """Per-arm-joint torque limits (Nm) at the current posture for a tool force of at most
    `tool_force` N, never above the Panda's own limits."""
    client = robot.client
    positions = [state[0] for state in client.getJointStates(robot.body, robot.movable_joints)]
    zeros = [0.0] * len(positions)
    linear, _ = client.calculateJacobian(robot.body, robot.ee_link, [0.0, 0.0, 0.0], positions, zeros, zeros)
    columns = np.asarray(linear)[:, : len(robot.arm_joints)]
    return np.minimum(tool_force * np.linalg.norm(columns, axis=0) + TORQUE_FLOOR, ARM_FORCES)


class GravityCompensation:
    """Cancels gravity on every robot link (a force at its centre of mass), once per substep:
    PyBullet clears external forces after each `stepSimulation`."""

    def __init__(self, robot: Panda, gravity: float) -> None:
        self.robot = robot
        client = robot.client
        masses = {link: client.getDynamicsInfo(robot.body, link)[0] for link in range(client.getNumJoints(robot.body))}
        self._links = [link for link, mass in masses.items() if mass > 0]
        self._lift = [(0.0, 0.0, -gravity * masses[link]) for link in self._links]

    def apply(self) -> None:
        client, body = self.robot.client, self.robot.body
        centres = client.getLinkStates(body, self._links)
        for link, lift, state in zip(self._links, self._lift, centres, strict=True):
            client.applyExternalForce(body, link, lift, state[0], client.WORLD_FRAME)
