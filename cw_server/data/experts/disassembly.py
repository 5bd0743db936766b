"""Scripted disassembly expert using privileged state (part and socket poses).

Phases, as a teleoperator would run them: hover over the part's handle, descend to the
grasp height, close the gripper and wait for the grasp to build up, pull steadily (the fit
resists; the expert keeps pulling until the part has risen past the engagement length),
then lift clear. Every command is a clipped proportional step; the hand is kept pointing
down. If the part is lost from the grasp, the expert opens and starts over.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cw_server.sim.controller import ROTATION_PER_UNIT, TRANSLATION_PER_UNIT
from cw_server.sim.frames import rotation_vector
from cw_server.sim.world import World
from cw_server.tasks.base import hand_down
from cw_server.tasks.disassembly import CLEARANCE_HEIGHT, DisassemblyTask

OPEN, CLOSED = -1.0, 1.0
HOVER = 0.03  # m above the grasp point while centring over the part
CENTRE_TOLERANCE = 0.002  # m in x-y before descending
GRASP_TOLERANCE = 0.0015  # m from the grasp point before closing
SQUEEZE_TOLERANCE = 0.0006  # m across the grasp (y): a hand off-centre on a fixed part loads one finger
LOST_DISTANCE = 0.012  # m between the hand and the part's grasp point: the grasp is lost
LIFT_MARGIN = 0.01  # m lifted beyond the clearance height, to be sure


@dataclass(frozen=True)
class ExpertSpeeds:
    """Largest commands (action units, 1 = 1 cm per step) per phase, and the grasp wait."""

    approach: float
    descend: float
    pull: float
    lift: float
    grasp_steps: int
    gain: float = 0.6  # proportional gain on position errors (action units per cm)


# Calibrated so that noisy demonstrations take about the paper's mean steps per demo
# (spike 69, flat 91, lid 90).
SPEEDS = {
    "disassembly_barbed_spike": ExpertSpeeds(approach=0.24, descend=0.18, pull=0.1, lift=0.18, grasp_steps=6),
    "disassembly_barbed_flat": ExpertSpeeds(approach=0.2, descend=0.15, pull=0.1, lift=0.15, grasp_steps=6),
    "disassembly_lidded_loose": ExpertSpeeds(approach=0.15, descend=0.11, pull=0.1, lift=0.12, grasp_steps=6),
}


class DisassemblyExpert:
    def __init__(self, task: DisassemblyTask, speeds: ExpertSpeeds | None = None) -> None:
        self.task = task
        self.speeds = speeds or SPEEDS[task.spec.task_id]
        self.phase = "approach"
        self._wait = 0
        self._grip_x = 0.0  # hand x - part x when the fingers closed

    def reset(self, world: World, rng: np.random.Generator) -> None:
        self.phase = "approach"
        self._wait = 0
        self._grip_x = 0.0

    def _move(self, world: World, target: np.ndarray, speed: float, climb: float | None = None) -> np.ndarray:
        """Clipped proportional step of the hand towards `target` (at most `speed`), plus
        keeping it pointing down; with `climb`, rise at that rate instead of servoing z
        while still centring in x-y (a fixed part held off-centre would load one finger)."""
        position, orientation = world.robot.ee_pose()
        step = self.speeds.gain * (target - position) / TRANSLATION_PER_UNIT
        if climb is not None:
            step[2] = 0.0
        norm = np.linalg.norm(step)
        if norm > speed:
            step *= speed / norm
        if climb is not None:
            step[2] = climb
        client = world.client
        down = hand_down(client).tolist()
        _, inverse = client.invertTransform([0, 0, 0], orientation.tolist())
        _, error = client.multiplyTransforms([0, 0, 0], down, [0, 0, 0], inverse)
        rotation = np.clip(0.5 * rotation_vector(np.array(error)) / ROTATION_PER_UNIT, -0.5, 0.5)
        return np.concatenate([step, rotation])

    def act(self, world: World) -> np.ndarray:
        task, speeds, scene = self.task, self.speeds, world.scene
        ee = world.robot.ee_pose()[0]
        grasp = scene.part_position() + [0.0, 0.0, task.geometry.grasp_height]
        offset = grasp - ee
        if self.phase in ("pull", "lift") and np.linalg.norm(offset) > LOST_DISTANCE:
            self.phase = "regrasp"  # the part slipped out: open, back off upwards, start over
        if self.phase == "regrasp":
            action = self._move(world, grasp + [0.0, 0.0, HOVER], speeds.approach)
            if ee[2] > grasp[2] + HOVER / 2:
                self.phase = "approach"
            return np.r_[action, OPEN]
        if self.phase == "approach":
            action = self._move(world, grasp + [0.0, 0.0, HOVER], speeds.approach)
            if np.linalg.norm(offset[:2]) < CENTRE_TOLERANCE:
                self.phase = "descend"
            return np.r_[action, OPEN]
        if self.phase == "descend":
            action = self._move(world, grasp, speeds.descend)
            if np.linalg.norm(offset) < GRASP_TOLERANCE and abs(offset[1]) < SQUEEZE_TOLERANCE:
                self.phase, self._wait, self._grip_x = "grasp", 0, -offset[0]
            return np.r_[action, OPEN]
        # Once closing, the hand keeps its place along the pads (x) rather than sliding over
        # the part, and stays centred across the grasp (y).
        held = grasp + [self._grip_x, 0.0, 0.0]
        if self.phase == "grasp":
            self._wait += 1
            if self._wait >= speeds.grasp_steps:
                self.phase = "pull"
            return np.r_[self._move(world, held, speeds.descend), CLOSED]
        socket_top = scene.socket_position()[2] + task.geometry.socket_top
        if self.phase == "pull":
            # Keep pulling steadily through the fit's resistance.
            action = self._move(world, held, speeds.approach, climb=speeds.pull)
            if scene.lift() > task.mechanics.engagement_length + 0.002:
                self.phase = "lift"
            return np.r_[action, CLOSED]
        # lift: bring the part's bottom clear of the socket top, then hold it there.
        rise = socket_top + CLEARANCE_HEIGHT + LIFT_MARGIN - scene.part_position()[2]
        return np.r_[self._move(world, np.r_[held[:2], ee[2] + rise], speeds.lift), CLOSED]


EXPERTS = {task_id: DisassemblyExpert for task_id in SPEEDS}
