"""Disassembly: pull a part out of a fixture that holds it with a friction fit.

Each task is a static socket (fixture) and a free part resting in it, both built from box
primitives. The fit is a fixed constraint from the part to the socket whose force is
capped (`changeConstraint(maxForce=F)`): it holds until the pull exceeds about F and then
lets the part move against F. What differs between the three tasks is the release:

* spike barb: a high force (25 N) over a short engagement (3 mm) with a fixed anchor
  (the barb springs back if the pull stops), then the constraint is removed and the part
  is free;
* flat barb: a moderate force (12 N) that persists over a long engagement (15 mm): the
  anchor ratchets up 1 mm behind the part, so the fit acts as sliding friction;
* loose lid: a low force (3 N) over 4 mm with a fixed anchor.

The forces lie between the part's weight (< 1 N) and what the 2 x 40 N friction grasp
holds (it slipped at 35-45 N when measured here, so the spike keeps a margin). Whether the
fit is engaged and where its anchor is are task state (`Scene.read_task_state` /
`write_task_state`), so a restored state resumes mid-release.

The fit is updated once per control step, before the step's physics (`Scene.before_step`):
it releases at the first step that finds the part past the engagement length, so at the
expert's pulling speed (about 1 mm per step) the release comes within a step of it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_server.sim.shapes import Box, create_box_body
from cw_server.sim.world import TABLE_TOP_Z, Scene, World
from cw_server.tasks.base import Task, TaskSpec, Workspace, hand_down, start_open_handed

CLEARANCE_HEIGHT = 0.02  # m the part must rise above the socket top to count as removed
FOLLOW_LAG = 0.001  # m the following anchor trails the part (flat barb)
RANDOMISATION = "socket position +-0.05 m"
SOCKET_RGBA = (0.55, 0.58, 0.62, 1.0)  # part and socket: visually similar, as in the paper
PART_RGBA = (0.60, 0.63, 0.67, 1.0)


@dataclass(frozen=True)
class FitGeometry:
    """Socket and part in their own frames; both origins at the socket's centre line.

    The socket frame sits on the table top; the part frame at its rest pose coincides with
    the socket frame raised by `seat_height` (the part's lowest box starts at z = 0 in its
    frame). `grasp_height` is where the fingertips' centre should be, in the part frame.
    """

    socket_boxes: tuple[Box, ...]
    part_boxes: tuple[Box, ...]
    seat_height: float  # m: height of the part frame above the socket frame at rest
    socket_top: float  # m: top of the socket (socket frame)
    grasp_height: float  # m: grasp point above the part frame
    part_mass: float


@dataclass(frozen=True)
class FitMechanics:
    release_force: float  # N: the constraint's force cap
    engagement_length: float  # m of lift over which the fit resists
    follows_part: bool  # anchor ratchets up behind the part (friction) or stays (spring-back)


def _walls(hole_x: float, hole_y: float, outer_x: float, outer_y: float, z0: float, height: float) -> list[Box]:
    """Four walls around a rectangular hole, from z0 to z0 + height."""
    side_y = (outer_y - hole_y) / 2
    side_x = (outer_x - hole_x) / 2
    zc = z0 + height / 2
    return [
        Box((outer_x, side_y, height), (0.0, (hole_y + side_y) / 2, zc)),
        Box((outer_x, side_y, height), (0.0, -(hole_y + side_y) / 2, zc)),
        Box((side_x, hole_y, height), ((hole_x + side_x) / 2, 0.0, zc)),
        Box((side_x, hole_y, height), (-(hole_x + side_x) / 2, 0.0, zc)),
    ]


def _barbed_geometry(stem: tuple[float, float, float], barb: tuple[float, float, float],
                     hole: tuple[float, float], mass: float) -> FitGeometry:
    """A block with a blind hole; the part is a stem with a barb near its tip below a
    grasp handle whose underside rests on the block."""
    floor, block = 0.004, (0.05, 0.05)
    depth = stem[2] + 0.001  # the stem hangs 1 mm above the hole's floor
    handle = (0.02, 0.012, 0.03)
    socket = [Box((*block, floor), (0.0, 0.0, floor / 2)), *_walls(*hole, *block, floor, depth)]
    part = [
        Box(stem, (0.0, 0.0, stem[2] / 2)),
        Box(barb, (0.0, 0.0, 0.003 + barb[2] / 2)),
        Box(handle, (0.0, 0.0, stem[2] + handle[2] / 2)),
    ]
    socket_top = floor + depth
    return FitGeometry(tuple(socket), tuple(part), seat_height=socket_top - stem[2], socket_top=socket_top,
                       grasp_height=stem[2] + 0.019, part_mass=mass)


def _lid_geometry() -> FitGeometry:
    """An open box (70 x 70 x 30 mm) whose lid plate rests on the walls, a skirt with 2 mm of
    play per side inside the opening and a knob on top to grasp."""
    floor, outer, opening, wall_h = 0.004, (0.07, 0.07), (0.06, 0.06), 0.026
    skirt, plate, knob = (0.056, 0.056, 0.006), (0.07, 0.07, 0.005), (0.02, 0.012, 0.03)
    socket = [Box((*outer, floor), (0.0, 0.0, floor / 2)), *_walls(*opening, *outer, floor, wall_h)]
    part = [
        Box(skirt, (0.0, 0.0, skirt[2] / 2)),
        Box(plate, (0.0, 0.0, skirt[2] + plate[2] / 2)),
        Box(knob, (0.0, 0.0, skirt[2] + plate[2] + knob[2] / 2)),
    ]
    socket_top = floor + wall_h
    return FitGeometry(tuple(socket), tuple(part), seat_height=socket_top - skirt[2], socket_top=socket_top,
                       grasp_height=skirt[2] + plate[2] + 0.019, part_mass=0.08)


@dataclass(frozen=True)
class DisassemblyRandomisation:
    socket_nominal: tuple[float, float] = (0.5, 0.0)
    socket_range: float = 0.05  # m, uniform in x and y
    start_height: float = 0.04  # m of the grasp point (open fingers' centre) above the part's


class DisassemblyTask(Task):
    def __init__(self, spec: TaskSpec, geometry: FitGeometry, mechanics: FitMechanics,
                 randomisation: DisassemblyRandomisation = DisassemblyRandomisation()) -> None:
        self.spec = spec
        self.geometry = geometry
        self.mechanics = mechanics
        self.randomisation = randomisation

    # --- scene -----------------------------------------------------------------------------------

    def build_scene(self, client: BulletClient) -> Scene:
        g, nominal = self.geometry, self.randomisation.socket_nominal
        self.client = client
        self.socket = create_box_body(client, list(g.socket_boxes), (nominal[0], nominal[1], TABLE_TOP_Z),
                                      rgba=SOCKET_RGBA, friction=0.5)
        self.part = create_box_body(client, list(g.part_boxes), (nominal[0], nominal[1], TABLE_TOP_Z + g.seat_height),
                                    mass=g.part_mass, rgba=PART_RGBA, friction=0.8)
        self.constraint: int | None = None
        self.anchor_height = g.seat_height  # part frame above the socket frame where the fit holds it
        self._engage(g.seat_height)
        return Scene(object_body=self.part, posed_bodies=[self.part, self.socket],
                     read_task_state=self._read_state, write_task_state=self._write_state,
                     before_step=self._update_fit)

    def _engage(self, anchor_height: float) -> None:
        client = self.client
        if self.constraint is None:
            self.constraint = client.createConstraint(
                self.part, -1, self.socket, -1, client.JOINT_FIXED, [0, 0, 0],
                parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, anchor_height])
        self.anchor_height = float(anchor_height)
        client.changeConstraint(self.constraint, jointChildPivot=[0, 0, self.anchor_height],
                                maxForce=self.mechanics.release_force)

    def _release(self) -> None:
        if self.constraint is not None:
            self.client.removeConstraint(self.constraint)
            self.constraint = None

    @property
    def engaged(self) -> bool:
        return self.constraint is not None

    def lift(self) -> float:
        """Height of the part above its rest pose in the socket (m)."""
        part_z = self.client.getBasePositionAndOrientation(self.part)[0][2]
        socket_z = self.client.getBasePositionAndOrientation(self.socket)[0][2]
        return part_z - socket_z - self.geometry.seat_height

    def _update_fit(self) -> None:
        if self.constraint is None:
            return
        lift = self.lift()
        if lift > self.mechanics.engagement_length:
            self._release()
        elif self.mechanics.follows_part:
            # Ratchet the anchor up behind the part: the position error stays at the lag,
            # enough to saturate the capped constraint, so it resists with F all the way.
            anchor = self.geometry.seat_height + lift - FOLLOW_LAG
            if anchor > self.anchor_height:
                self._engage(anchor)

    def _read_state(self) -> np.ndarray:
        return np.array([1.0 if self.engaged else 0.0, self.anchor_height])

    def _write_state(self, values: np.ndarray) -> None:
        engaged, anchor_height = float(values[0]), float(values[1])
        if engaged > 0.5:
            self._engage(anchor_height)
        else:
            self._release()
            self.anchor_height = anchor_height

    # --- episode ---------------------------------------------------------------------------------

    def socket_position(self) -> np.ndarray:
        return np.array(self.client.getBasePositionAndOrientation(self.socket)[0])

    def part_position(self) -> np.ndarray:
        return np.array(self.client.getBasePositionAndOrientation(self.part)[0])

    def initialise(self, world: World, rng: np.random.Generator) -> None:
        r, g, client = self.randomisation, self.geometry, world.client
        socket_xy = np.array(r.socket_nominal) + rng.uniform(-r.socket_range, r.socket_range, size=2)
        client.resetBasePositionAndOrientation(self.socket, [*socket_xy, TABLE_TOP_Z], [0, 0, 0, 1])
        client.resetBasePositionAndOrientation(self.part, [*socket_xy, TABLE_TOP_Z + g.seat_height], [0, 0, 0, 1])
        # The open hand starts above the nominal socket position, pointing down: the expert
        # has to find the part within the randomisation range.
        grasp_z = TABLE_TOP_Z + g.seat_height + g.grasp_height
        ee_start = np.array([*r.socket_nominal, grasp_z + r.start_height])
        start_open_handed(world, ee_start, hand_down(client))

    def completed(self, world: World) -> bool:
        """Removed: the fit released (the part rose past the engagement length) and the
        part's lowest point at least 2 cm above the socket top."""
        part_bottom = self.part_position()[2]  # the part frame is its lowest face
        clear = part_bottom - (self.socket_position()[2] + self.geometry.socket_top) >= CLEARANCE_HEIGHT
        return bool(not self.engaged and clear)


def _spec(task_id: str, max_steps: int) -> TaskSpec:
    return TaskSpec(task_id, "disassembly", action_dim=7, max_episode_steps=max_steps,
                    randomisation=RANDOMISATION, paper_demos=200,
                    workspace=Workspace((0.40, -0.10, 0.0), (0.61, 0.11, 0.15)))


def _barbed_spike() -> Task:
    # A 6 x 6 mm spike, 18 mm long, with a 9 x 9 x 4 mm barb, in an 11 x 11 mm hole.
    geometry = _barbed_geometry(stem=(0.006, 0.006, 0.018), barb=(0.009, 0.009, 0.004), hole=(0.011, 0.011),
                                mass=0.04)
    mechanics = FitMechanics(release_force=25.0, engagement_length=0.003, follows_part=False)
    return DisassemblyTask(_spec("disassembly_barbed_spike", 150), geometry, mechanics)


def _barbed_flat() -> Task:
    # A 24 x 3 mm blade, 22 mm long, with a 26 x 4 x 4 mm barb, in a 27 x 6 mm slot.
    geometry = _barbed_geometry(stem=(0.024, 0.003, 0.022), barb=(0.026, 0.004, 0.004), hole=(0.027, 0.006),
                                mass=0.05)
    mechanics = FitMechanics(release_force=12.0, engagement_length=0.015, follows_part=True)
    return DisassemblyTask(_spec("disassembly_barbed_flat", 200), geometry, mechanics)


def _lidded_loose() -> Task:
    mechanics = FitMechanics(release_force=3.0, engagement_length=0.004, follows_part=False)
    return DisassemblyTask(_spec("disassembly_lidded_loose", 200), _lid_geometry(), mechanics)


FACTORIES = {
    "disassembly_barbed_spike": _barbed_spike,
    "disassembly_barbed_flat": _barbed_flat,
    "disassembly_lidded_loose": _lidded_loose,
}
