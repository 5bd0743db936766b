"""Scripted insertion expert using privileged state (plug and socket poses).

It servoes the plug, not the hand: first it rotates the hand until the plug is upright
(undoing the random tilt in the grasp), then it centres the plug tip over the hole, then
it descends. Once the tip is in the hole the walls hold the plug, so the expert stops
correcting the plug's rotation and position (wrenching a constrained plug only twists it
in the grasp) and instead keeps the controller's target close to the measured hand, so
that hand jitter cannot wind up into a large sideways force; if the descent stalls it
backs off and tries again. Every command is a clipped
proportional step, as a teleoperator's would be.
"""
from __future__ import annotations

import numpy as np

from cw_server.sim.controller import ROTATION_PER_UNIT, TRANSLATION_PER_UNIT
from cw_server.sim.frames import rotation_vector
from cw_server.sim.world import World
from cw_server.tasks.insertion import InsertionTask

ALIGN_TOLERANCE = np.deg2rad(3.0)  # rad of plug tilt below which the expert translates
CENTRE_TOLERANCE = 0.00025  # m: the 0.75 mm lead-in and mouth centring take it from here
HOVER = 0.01  # m of the plug tip above the socket top while centring
SPEED = 0.2  # action units per step: about 2 mm and 10 mrad, a careful teleoperator's pace
DESCENT = 0.15  # action units per step once centred
MOUTH_DESCENT = 0.05  # action units per step through the lead-in, centring as it goes
APPROACH_SLOWDOWN = 0.003  # m above the socket top where the descent slows to MOUTH_DESCENT
PUSH_LEAD = 0.003  # m the controller target may lead the hand downwards in the hole
STALL_STEPS = 6  # steps without 0.5 mm of progress in the hole before backing off
BACK_OFF_STEPS = 4  # at least; then on until the tip is clear of the socket (a jam can sit deep)
MAX_BACK_OFF_STEPS = 15


class InsertionExpert:
    def __init__(self, task: InsertionTask, gain: float = 1.0, align: bool = True) -> None:
        self.task = task
        self.gain = gain  # fraction of the remaining error corrected per step
        # False: skip the alignment step and push the plug in at whatever tilt it has (the
        # ablation that measures whether misaligned plugs jam, benchmarks/bench_insertion.py).
        self.align = align

    def reset(self, world: World, rng: np.random.Generator) -> None:
        self._best_depth = np.inf
        self._stalled = 0
        self._backing_off = 0
        self._committed = False

    def act(self, world: World) -> np.ndarray:
        client, geometry, scene = world.client, self.task.geometry, world.scene
        plug_position, plug_orientation = map(np.array, client.getBasePositionAndOrientation(scene.plug))
        socket_position = scene.socket_position()
        _, to_upright = client.invertTransform([0, 0, 0], plug_orientation.tolist())
        rotation = rotation_vector(np.array(to_upright)) if self.align else np.zeros(3)
        tip_bottom = plug_position[2] - geometry.tip_size[2] / 2
        socket_top = socket_position[2] + geometry.socket_depth
        offset_xy = socket_position[:2] - plug_position[:2]
        action = np.zeros(6)
        if self._backing_off > 0:  # lift clear of the mouth, then align and approach afresh
            self._backing_off += 1
            clear = tip_bottom > socket_top and self._backing_off > BACK_OFF_STEPS + 1
            if clear or self._backing_off > MAX_BACK_OFF_STEPS:
                self._backing_off = 0
            else:
                action[2] = SPEED
                return action
        if tip_bottom < socket_top:
            in_mouth = tip_bottom > socket_top - geometry.chamfer
            return self._in_hole(world, action, tip_bottom, offset_xy if in_mouth else None)
        self._best_depth, self._stalled = np.inf, 0
        action[3:6] = self.gain * rotation / ROTATION_PER_UNIT
        if np.linalg.norm(rotation) < ALIGN_TOLERANCE:
            action[:2] = self.gain * offset_xy / TRANSLATION_PER_UNIT
            # Commit to the descent once centred; a wobble of up to 3x the tolerance on the
            # way down does not send the plug back to hover (hysteresis).
            error = np.linalg.norm(offset_xy)
            self._committed = error < (3 * CENTRE_TOLERANCE if self._committed else CENTRE_TOLERANCE)
            if self._committed:  # descend steadily, slowing down for the last 3 mm to the mouth
                near_mouth = tip_bottom < socket_top + APPROACH_SLOWDOWN
                action[2] = -(MOUTH_DESCENT if near_mouth else DESCENT)
            else:
                action[2] = self.gain * (socket_top + HOVER - tip_bottom) / TRANSLATION_PER_UNIT
        return np.clip(action, -SPEED, SPEED)

    def _in_hole(self, world: World, action: np.ndarray, tip_bottom: float,
                 mouth_offset: np.ndarray | None) -> np.ndarray:
        """Push down with a bounded lead; back off for a few steps after a stall.

        In the lead-in (`mouth_offset` given) the plug is still centred on the hole; deeper,
        the walls centre it and only the target's windup is bled off."""
        hand = world.ee_pose()[:3]
        lag = hand - world.controller.target_position  # windup of the target against the walls
        if tip_bottom < self._best_depth - 0.0005:
            self._best_depth, self._stalled = tip_bottom, 0
        else:
            self._stalled += 1
        if self._stalled >= STALL_STEPS:
            self._stalled, self._backing_off, self._best_depth = 0, 1, np.inf
            self._committed = False
        if mouth_offset is not None:  # the arm is stiff: the lead-in alone cannot centre it
            action[:2] = self.gain * mouth_offset / TRANSLATION_PER_UNIT
            action[2] = -MOUTH_DESCENT
        else:
            action[:2] = lag[:2] / TRANSLATION_PER_UNIT
            action[2] = max(-DESCENT, (lag[2] - PUSH_LEAD) / TRANSLATION_PER_UNIT)
        return np.clip(action, -SPEED, SPEED)


EXPERTS = {task_id: InsertionExpert for task_id in ("insertion_usb", "insertion_peg", "insertion_power")}
