"""Scripted insertion expert using privileged state (plug and socket poses).

It servoes the plug, not the hand: first it rotates the hand until the plug is upright
(undoing the random tilt in the grasp), then it centres the plug tip over the hole, then
it descends. Every command is a clipped proportional step, as a teleoperator's would be.
"""
from __future__ import annotations

import numpy as np

from cw_server.sim.controller import ROTATION_PER_UNIT, TRANSLATION_PER_UNIT
from cw_server.sim.world import World
from cw_server.tasks.insertion import InsertionTask

ALIGN_TOLERANCE = np.deg2rad(1.0)
CENTRE_TOLERANCE = 0.0005  # m
HOVER = 0.01  # m of the plug tip above the socket top while centring


def rotation_vector(quaternion: np.ndarray) -> np.ndarray:
    """Axis * angle of an xyzw quaternion (shortest rotation)."""
    q = quaternion if quaternion[3] >= 0 else -quaternion
    sin_half = np.linalg.norm(q[:3])
    if sin_half < 1e-12:
        return np.zeros(3)
    return q[:3] / sin_half * 2.0 * np.arctan2(sin_half, q[3])


class InsertionExpert:
    def __init__(self, task: InsertionTask, gain: float = 1.0) -> None:
        self.task = task
        self.gain = gain

    def reset(self, world: World, rng: np.random.Generator) -> None:
        """Stateless: every action is computed from the current poses."""

    def act(self, world: World) -> np.ndarray:
        client, geometry = world.client, self.task.geometry
        plug_position, plug_orientation = map(np.array, client.getBasePositionAndOrientation(self.task.plug))
        socket_position = np.array(client.getBasePositionAndOrientation(self.task.socket)[0])
        _, to_upright = client.invertTransform([0, 0, 0], plug_orientation.tolist())
        rotation = rotation_vector(np.array(to_upright))
        tip_bottom = plug_position[2] - geometry.tip_size[2] / 2
        socket_top = socket_position[2] + geometry.socket_depth
        offset_xy = socket_position[:2] - plug_position[:2]
        action = np.zeros(6)
        action[3:6] = rotation / ROTATION_PER_UNIT
        if np.linalg.norm(rotation) < ALIGN_TOLERANCE * 3:
            action[:2] = offset_xy / TRANSLATION_PER_UNIT
            centred = np.linalg.norm(offset_xy) < CENTRE_TOLERANCE
            hover_z = socket_top + HOVER
            if centred or tip_bottom < socket_top:
                action[2] = -0.5  # descend steadily into the hole
            else:
                action[2] = (hover_z - tip_bottom) / TRANSLATION_PER_UNIT
        return np.clip(self.gain * action, -1.0, 1.0)


EXPERTS = {task_id: InsertionExpert for task_id in ("insertion_usb", "insertion_peg", "insertion_power")}
