"""Scripted screwing experts (privileged state: the part's joint angle and slide).

A small state machine, one grasp per cycle: approach the grasp point from above, close,
twist with the part (servoing the hand onto the part's grasp point as it descends along
the thread), open, twist back to the nearest pair of flats, and grasp again, until the
part has turned by the task's target. The wrist's travel bounds a cycle: 120 deg for the
hex nut (two sixths of a turn), 135 deg for the octagonal bulb; the valve is turned by
half a turn in one grasp, the hand orbiting the axis with the spoke it holds.
"""
from __future__ import annotations

import numpy as np

from cw_server.sim.controller import ROTATION_PER_UNIT, TRANSLATION_PER_UNIT, gripper_opening
from cw_server.sim.frames import rotation_matrix
from cw_server.sim.world import World
from cw_server.tasks.screwing import ScrewingTask

OPEN, CLOSED = -1.0, 1.0
APPROACH, DESCEND, CLOSE, TWIST, RELEASE, UNTWIST, DONE = range(7)
GRIP_STEPS = 4  # control steps for the fingers to close or open
POSITION_TOLERANCE = 0.0015  # m: close enough to descend / to close
YAW_TOLERANCE = np.deg2rad(2.0)


def wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def hand_yaw(world: World) -> float:
    """World yaw of the hand's x axis (the fingers close along (sin, -cos) of it)."""
    rotation = rotation_matrix(world.ee_pose())
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


class ScrewingExpert:
    def __init__(self, task: ScrewingTask, speed: float = 0.8, cycle_deg: float | None = None,
                 gain: float = 1.0, open_grip: float = OPEN) -> None:
        self.task = task
        self.open_grip = open_grip  # gripper command while not holding (partly open near spokes)
        self.speed = speed  # twisting rate in rotation units per step (1 = 0.05 rad)
        symmetry = task.geometry.symmetry
        if cycle_deg is None:  # as many symmetry steps as fit in ~120-135 deg of wrist travel
            cycle = symmetry * max(1, int(np.deg2rad(136.0) // symmetry)) if symmetry < 2 * np.pi else np.inf
        else:
            cycle = np.deg2rad(cycle_deg)
        self.cycle = cycle
        self.gain = gain
        self.phase = APPROACH
        self.counter = 0
        self.grasp_yaw = task.mechanics.start_yaw
        self.cycle_start_angle = 0.0

    def reset(self, world: World, rng: np.random.Generator) -> None:
        self.phase, self.counter = APPROACH, 0
        self.grasp_yaw = self.task.mechanics.start_yaw
        self.cycle_start_angle = 0.0

    # --- helpers ---------------------------------------------------------------------------------

    def _regrasp_yaw(self, world: World) -> float:
        """Hand yaw across the part's flats that is nearest the start yaw."""
        m, g = self.task.mechanics, self.task.geometry
        aligned = m.start_yaw - world.scene.angle()  # the start grasp turned with the part
        if g.symmetry >= 2 * np.pi:
            return wrap(aligned)
        k = np.round((m.start_yaw - aligned) / g.symmetry)
        return float(aligned + k * g.symmetry)

    def _servo(self, world: World, position: np.ndarray, yaw: float, grip: float,
               yaw_rate: float | None = None) -> np.ndarray:
        """Proportional step towards a pointing-down hand pose; `yaw_rate` (units) overrides
        the yaw servo with a constant turn."""
        ee = world.ee_pose()
        action = np.zeros(7)
        action[:3] = (position - ee[:3]) / TRANSLATION_PER_UNIT
        z_axis = rotation_matrix(ee)[:, 2]  # should point down
        tilt = np.cross(z_axis, [0.0, 0.0, -1.0])  # rotation vector (small angles) to level it
        action[3:5] = tilt[:2] / ROTATION_PER_UNIT
        if yaw_rate is None:
            action[5] = wrap(yaw - hand_yaw(world)) / ROTATION_PER_UNIT
        else:
            action[5] = yaw_rate
        action[:6] = np.clip(self.gain * action[:6], -1.0, 1.0)
        action[6] = grip
        return action

    # --- the state machine -----------------------------------------------------------------------

    def act(self, world: World) -> np.ndarray:
        task, m, scene = self.task, self.task.mechanics, world.scene
        angle = scene.angle()
        sense = np.sign(m.target_angle)  # + clockwise (joint sense); the hand yaw turns by -sense
        if self.phase != DONE and scene.completed(world):
            self.phase = DONE
        if self.phase == DONE:
            point, _ = task.grasp_pose(angle, self.grasp_yaw)
            return self._servo(world, self._thread_point(world, point), self.grasp_yaw, CLOSED)

        if self.phase in (APPROACH, DESCEND):
            clearance = m.start_clearance if self.phase == APPROACH else 0.0
            point, _ = task.grasp_pose(angle, self.grasp_yaw, clearance=clearance)
            point = self._thread_point(world, point)
            action = self._servo(world, point, self.grasp_yaw, self.open_grip)
            aligned = abs(wrap(self.grasp_yaw - hand_yaw(world))) < YAW_TOLERANCE
            opened = np.all(np.abs(world.robot.finger_positions() - gripper_opening(self.open_grip)) < 0.002)
            if np.linalg.norm(point - world.ee_pose()[:3]) < POSITION_TOLERANCE and aligned and opened:
                self.phase = DESCEND if self.phase == APPROACH else CLOSE
                self.counter = 0
            return action

        if self.phase == CLOSE:
            point, _ = task.grasp_pose(angle, self.grasp_yaw)
            self.counter += 1
            if self.counter >= GRIP_STEPS:
                self.phase, self.counter = TWIST, 0
                self.cycle_start_angle = angle
            return self._servo(world, self._thread_point(world, point), self.grasp_yaw, CLOSED)

        if self.phase == TWIST:
            turned = (angle - self.cycle_start_angle) * sense
            yaw_now = hand_yaw(world)
            point, _ = task.grasp_pose(angle + sense * self.speed * ROTATION_PER_UNIT, yaw_now)
            remaining = abs(m.target_angle) - angle * sense
            rate = -sense * min(self.speed, max(remaining, 0.0) / ROTATION_PER_UNIT + 0.1)
            action = self._servo(world, self._thread_point(world, point), yaw_now, CLOSED, yaw_rate=rate)
            if turned >= self.cycle - np.deg2rad(1.0):
                self.phase, self.counter = RELEASE, 0
            return action

        if self.phase == RELEASE:
            point, _ = task.grasp_pose(angle, hand_yaw(world))
            self.counter += 1
            if self.counter >= GRIP_STEPS:
                self.phase, self.counter = UNTWIST, 0
                self.grasp_yaw = self._regrasp_yaw(world)
            return self._servo(world, self._thread_point(world, point), hand_yaw(world), self.open_grip)

        # UNTWIST: back to the flats nearest the start yaw, open, then grasp again
        point, _ = task.grasp_pose(angle, self.grasp_yaw)
        point = self._thread_point(world, point)
        action = self._servo(world, point, self.grasp_yaw, self.open_grip)
        if abs(wrap(self.grasp_yaw - hand_yaw(world))) < YAW_TOLERANCE:
            self.phase, self.counter = DESCEND, 0
        return action

    def _thread_point(self, world: World, point: np.ndarray) -> np.ndarray:
        """A grasp point from `grasp_pose` (nominal thread) moved to the measured slide."""
        m = self.task.mechanics
        nominal = m.pitch * world.scene.angle() / (2 * np.pi)
        return point - np.array([0.0, 0.0, world.scene.slide() - nominal])


class ValveExpert(ScrewingExpert):
    """Half a turn in one grasp, at a deliberate pace; the fingers open only to 16 mm each
    so that they fit between the hub and the rim."""

    def __init__(self, task: ScrewingTask) -> None:
        super().__init__(task, speed=0.42, open_grip=0.2)


EXPERTS = {"screwing_bulb": ScrewingExpert, "screwing_nut": ScrewingExpert, "screwing_valve": ValveExpert}
