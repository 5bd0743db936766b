"""Simulator-fault detection: has the last control step left physics behind?

A rigid-body solver can blow up (a part shot out of a jammed fit, bodies pushed deep into
each other, NaNs from a degenerate contact), and an episode that goes on after that scores
nonsense. `detect_fault` is run once per control step, after the world stepped, and
names what is unphysical; the environment then ends the episode as a failure with
`info["sim_fault"]`, and the episode record and the metrics count it.

The bounds are well outside anything the benchmark does physically (measured over expert
episodes of every task, benchmarks/RESULTS.md "Episode physics"): the arm moves the hand
at about 0.1 m/s and parts at most 1 m/s, a part dropped from the table reaches 3.8 m/s
at the floor, and contacts penetrate about a millimetre at most.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pybullet_utils.bullet_client import BulletClient

if TYPE_CHECKING:
    from cw_server.sim.world import World

LINEAR_SPEED_LIMIT = 5.0  # m/s of any body's base, or averaged over a control step by any tracked frame
ANGULAR_SPEED_LIMIT = 200.0  # rad/s of any body's base
JOINT_SPEED_LIMIT = 100.0  # rad/s (revolute) or m/s (prismatic) of any joint; the Panda's limit is 2.6 rad/s
PENETRATION_LIMIT = 0.01  # m: ten times the contact recipe's sub-millimetre penetration


def detect_fault(world: World) -> str | None:
    """What is unphysical after the control step `world` just took ("; "-joined), or None.

    Checks every body: non-finite base pose, velocity or joint state; base or joint speed
    above its limit; every contact point of the last physics substep for penetration
    deeper than PENETRATION_LIMIT; and, because a blow-up can be damped again within the
    step, how far each tracked frame (gel pads, posed bodies and their links) travelled
    since the step began."""
    client = world.client
    faults: list[str] = []
    for body in range(client.getNumBodies()):
        faults += _body_faults(client, body)
    deepest = min(client.getContactPoints(), key=lambda point: point[8], default=None)
    if deepest is not None and -deepest[8] > PENETRATION_LIMIT:
        faults.append(f"penetration {1e3 * -deepest[8]:.1f} mm between body {deepest[1]} link {deepest[3]} "
                      f"and body {deepest[2]} link {deepest[4]} (limit {1e3 * PENETRATION_LIMIT:.0f} mm)")
    travel = np.linalg.norm(world.tracked_poses()[:, :3] - world.motion_reference[:, :3], axis=1)
    if travel.size and travel.max() > LINEAR_SPEED_LIMIT * world.physics.control_dt:
        (body, link), distance = world.tracked_frames[int(np.argmax(travel))], float(travel.max())
        faults.append(f"body {body} link {link} travelled {distance:.2f} m in one control step "
                      f"(limit {LINEAR_SPEED_LIMIT * world.physics.control_dt:.2f} m)")
    return "; ".join(faults) if faults else None


def _body_faults(client: BulletClient, body: int) -> list[str]:
    position, orientation = client.getBasePositionAndOrientation(body)
    linear, angular = client.getBaseVelocity(body)
    joints = client.getJointStates(body, range(client.getNumJoints(body))) if client.getNumJoints(body) else []
    joint_positions = np.array([j[0] for j in joints], dtype=float)
    joint_speeds = np.abs(np.array([j[1] for j in joints], dtype=float))
    values = np.concatenate([position, orientation, linear, angular, joint_positions, joint_speeds])
    if not np.all(np.isfinite(values)):
        return [f"non-finite state of body {body}"]
    faults = []
    speed, spin = float(np.linalg.norm(linear)), float(np.linalg.norm(angular))
    if speed > LINEAR_SPEED_LIMIT:
        faults.append(f"body {body} moves at {speed:.1f} m/s (limit {LINEAR_SPEED_LIMIT:.0f})")
    if spin > ANGULAR_SPEED_LIMIT:
        faults.append(f"body {body} spins at {spin:.0f} rad/s (limit {ANGULAR_SPEED_LIMIT:.0f})")
    if joint_speeds.size and joint_speeds.max() > JOINT_SPEED_LIMIT:
        joint = int(np.argmax(joint_speeds))
        faults.append(f"joint {joint} of body {body} moves at {joint_speeds[joint]:.0f} per s "
                      f"(limit {JOINT_SPEED_LIMIT:.0f})")
    return faults
