"""Insertion: a plug held in the gripper above a socket with a sub-millimetre fit.

The socket is four box walls around a rectangular hole (primitive geometry keeps the
clearance exact); the plug is a grasped body box with a narrower tip box below it. A plug
tilted in the grasp by more than the clearance allows jams on the socket rim, so the
robot has to align before it pushes, as the paper's insertion tasks demand.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_server.sim.shapes import Box, create_box_body
from cw_server.sim.world import TABLE_TOP_Z, Scene, World
from cw_server.tasks.base import Task, TaskSpec

GRIP_CLOSED = 1.0
SETTLE_STEPS = 3  # control steps for the fingers to close on the plug before the episode


@dataclass(frozen=True)
class InsertionGeometry:
    tip_size: tuple[float, float, float]  # x, y, z of the inserted part (m)
    body_size: tuple[float, float, float]  # x, y (= grasp thickness), z of the grasped part
    clearance: float  # total clearance per axis (m): hole = tip + clearance
    socket_depth: float
    wall_thickness: float = 0.006
    plug_mass: float = 0.03

    def socket_walls(self) -> list[Box]:
        hole_x = self.tip_size[0] + self.clearance
        hole_y = self.tip_size[1] + self.clearance
        w, d = self.wall_thickness, self.socket_depth
        return [
            Box((hole_x + 2 * w, w, d), (0.0, (hole_y + w) / 2, d / 2)),
            Box((hole_x + 2 * w, w, d), (0.0, -(hole_y + w) / 2, d / 2)),
            Box((w, hole_y, d), ((hole_x + w) / 2, 0.0, d / 2)),
            Box((w, hole_y, d), (-(hole_x + w) / 2, 0.0, d / 2)),
        ]

    def plug_boxes(self) -> list[Box]:
        """Plug frame at the tip's centre; the body sits on top of the tip."""
        tip_half, body_half = self.tip_size[2] / 2, self.body_size[2] / 2
        return [Box(self.tip_size), Box(self.body_size, (0.0, 0.0, tip_half + body_half))]

    @property
    def grasp_offset(self) -> float:
        """Height of the grasp point (body centre) above the plug frame."""
        return self.tip_size[2] / 2 + self.body_size[2] / 2


@dataclass(frozen=True)
class InsertionRandomisation:
    socket_nominal: tuple[float, float] = (0.5, 0.0)
    socket_range: float = 0.05  # m, uniform in x and y
    plug_rotation_deg: float = 10.0  # uniform, about the grasp axis
    start_height: float = 0.05  # m of the plug tip above the socket top


class InsertionTask(Task):
    def __init__(self, spec: TaskSpec, geometry: InsertionGeometry,
                 randomisation: InsertionRandomisation = InsertionRandomisation()) -> None:
        self.spec = spec
        self.geometry = geometry
        self.randomisation = randomisation

    def build_scene(self, client: BulletClient) -> Scene:
        nominal = self.randomisation.socket_nominal
        self.socket = create_box_body(client, self.geometry.socket_walls(), (nominal[0], nominal[1], TABLE_TOP_Z),
                                      rgba=(0.25, 0.27, 0.3, 1.0), friction=0.3)
        self.plug = create_box_body(client, self.geometry.plug_boxes(), (nominal[0], nominal[1], 0.3),
                                    mass=self.geometry.plug_mass, rgba=(0.85, 0.85, 0.88, 1.0), friction=0.8)
        return Scene(object_body=self.plug, posed_bodies=[self.plug, self.socket])

    def initialise(self, world: World, rng: np.random.Generator) -> None:
        r, g, client = self.randomisation, self.geometry, world.client
        socket_xy = np.array(r.socket_nominal) + rng.uniform(-r.socket_range, r.socket_range, size=2)
        plug_rotation = np.deg2rad(rng.uniform(-r.plug_rotation_deg, r.plug_rotation_deg))
        client.resetBasePositionAndOrientation(self.socket, [*socket_xy, TABLE_TOP_Z], [0, 0, 0, 1])
        # The hand starts above the nominal socket position, pointing down.
        tip_z = TABLE_TOP_Z + g.socket_depth + r.start_height + g.tip_size[2] / 2
        ee_start = np.array([*r.socket_nominal, tip_z + g.grasp_offset])
        down = np.array(client.getQuaternionFromEuler([np.pi, 0.0, 0.0]))
        world.robot.place_hand(ee_start, down, finger_opening=g.body_size[1] / 2 + 0.0002)
        tilt = client.getQuaternionFromEuler([0.0, plug_rotation, 0.0])
        plug_position, plug_orientation = client.multiplyTransforms(
            ee_start.tolist(), [0, 0, 0, 1], [0.0, 0.0, -g.grasp_offset], tilt)
        client.resetBasePositionAndOrientation(self.plug, plug_position, plug_orientation)
        world.controller.sync_target_to_robot()
        world.controller.gripper_command = GRIP_CLOSED
        for _ in range(SETTLE_STEPS):
            world.step(np.zeros(6))

    def completed(self, world: World) -> bool:
        """Seated: the tip within 1 mm of the socket floor and centred within the clearance."""
        client, g = world.client, self.geometry
        plug = world.object_pose()
        socket = np.array(client.getBasePositionAndOrientation(self.socket)[0])
        tip_bottom = plug[2] - g.tip_size[2] / 2
        centred = np.all(np.abs(plug[:2] - socket[:2]) <= g.clearance)
        return bool(tip_bottom - socket[2] < 0.001 and centred)


INSERTION_RANDOMISATION = "plug rotation +-10 deg + socket position +-0.05 m"


def _insertion_usb() -> Task:
    spec = TaskSpec("insertion_usb", "insertion", action_dim=6, max_episode_steps=150,
                    randomisation=INSERTION_RANDOMISATION, paper_demos=201)
    # USB-A: 12.0 x 4.5 mm tongue in a 12.6 x 5.1 mm receptacle (0.3 mm per side).
    geometry = InsertionGeometry(tip_size=(0.012, 0.0045, 0.012), body_size=(0.016, 0.008, 0.02),
                                 clearance=0.0006, socket_depth=0.012)
    return InsertionTask(spec, geometry)


FACTORIES = {"insertion_usb": _insertion_usb}
