"""Disassembly: pull a part out of a fixture that holds it with a friction fit.

Each task is a static socket (fixture) and a part resting in it, both built from box
primitives. The fit is Coulomb friction along the socket's axis: it resists the part's
axial motion with any force up to a holding force F(lift) that depends on how far the part
has come out, and never pushes it back. What differs between the three tasks is F(lift),
a piecewise-linear profile (`FitMechanics.profile`, lift in mm -> N):

* spike barb: 15 N seated, rising to a 25 N peak at 2 mm as the barb passes the lip, free
  at 3 mm (a short, high peak, then nothing);
* flat barb: 12 N sustained over 14 mm, free at 15 mm (long sliding friction);
* loose lid: 3 N over 3 mm, free at 4 mm (low).

Mechanism. The part is the last link of an invisible fixed-base chain at the socket (no
collision shapes, 1 g links): prismatic along the socket axis, then across it in x and y,
then a spherical joint carrying the part. The chain adds no constraint of its own, so the
part moves and turns as freely as a loose body: sideways it meets only the socket's walls
and contact friction. The axial joint has a velocity motor with target speed 0 and
maximum force F(lift), set before every physics substep
(`DisassemblyScene.before_substep`): Bullet's solver then applies whatever force up to F
stops the axial motion (stiction) and exactly F against it when the pull is larger
(sliding), at velocity level with no position target, so a part let go mid-pull stays
where it is. Past the profile's end the fit is released
for good: a part dropped back into its socket sits loose.

Where it differs from a real fit. At rest the fit's stiction carries the part's weight
(the seat could too, and Bullet's solver settles on the fit), so a sideways push on the
seated part meets no seat friction: only the walls stop it, at the clearance. Stiction at
velocity level has no memory of where the part stuck, so the solver's small residual while
the fingers squeeze lets a part held in a closed, still hand creep (in 5 s about 1 mm on
the flat barb, 0.1 mm on the others; benchmarks/RESULTS.md). A stick point that followed
the part within 20 um (position level) did not remove it and made the fit fight the arm.

v1 used a fixed constraint with `changeConstraint(maxForce=F)`: the cap acts per row
(25 N up plus 25 N sideways on the spike) and its anchor pulled a part let go mid-pull back
into its seat (benchmarks/RESULTS.md, "Disassembly fits v2", reproduces it as baseline).

The forces lie between the part's weight (< 1 N) and what the 2 x 40 N friction grasp
holds (it slipped at 35-45 N when measured here, so the spike keeps a margin). Whether the
fit is engaged and the chain's joint positions and velocities are task state
(`DisassemblyScene.read_task_state` / `write_task_state`), so a restored state continues
exactly. They belong to one world's scene, never to the task: two environments that share
one task object have two independent fits.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_server.sim.frames import frame_pose
from cw_server.sim.shapes import Box, compound_shapes, create_box_body
from cw_server.sim.world import TABLE_TOP_Z, World
from cw_server.tasks.base import Task, TaskScene, TaskSpec, Workspace, hand_down, start_open_handed

CLEARANCE_HEIGHT = 0.02  # m the part must rise above the socket top to count as removed
CHAIN_LINK_MASS = 0.001  # kg of each of the 3 invisible links carrying the part (40-80 g)
AXIAL, ACROSS_X, ACROSS_Y, PART_LINK = 0, 1, 2, 3  # the fit chain's joints; the part is the last link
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
    """The fit's axial holding force as a piecewise-linear profile of the lift."""

    profile: tuple[tuple[float, float], ...]  # (lift m, holding force N), lifts increasing, last force 0

    @property
    def engagement_length(self) -> float:
        """Lift (m) past which the fit is released."""
        return self.profile[-1][0]

    @property
    def peak_force(self) -> float:
        return max(force for _, force in self.profile)

    def holding_force(self, lift: float) -> float:
        """Largest axial force (N) the fit exerts at this lift (pushed deeper: as seated)."""
        lifts, forces = zip(*self.profile, strict=True)
        return float(np.interp(lift, lifts, forces))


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


@dataclass(frozen=True)
class DisassemblyTask(Task):
    geometry: FitGeometry
    mechanics: FitMechanics
    randomisation: DisassemblyRandomisation = DisassemblyRandomisation()

    def build_scene(self, client: BulletClient) -> DisassemblyScene:
        return DisassemblyScene(client, self)


class DisassemblyScene(TaskScene):
    """The socket, the part on its fit chain and whether the fit still holds, in one world."""

    part_link = PART_LINK  # the part is this link of the body `part`

    def __init__(self, client: BulletClient, task: DisassemblyTask) -> None:
        g, nominal = task.geometry, task.randomisation.socket_nominal
        self.task = task
        self.socket = create_box_body(client, list(g.socket_boxes), (nominal[0], nominal[1], TABLE_TOP_Z),
                                      rgba=SOCKET_RGBA, friction=0.5)
        collision, visual = compound_shapes(client, list(g.part_boxes), PART_RGBA)
        links = PART_LINK + 1
        # The chain's base sits at the part's rest pose, so the axial joint's position is the lift.
        self.part = client.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
            basePosition=[nominal[0], nominal[1], TABLE_TOP_Z + g.seat_height], baseOrientation=[0, 0, 0, 1],
            linkMasses=[CHAIN_LINK_MASS] * PART_LINK + [g.part_mass],
            linkCollisionShapeIndices=[-1] * PART_LINK + [collision],
            linkVisualShapeIndices=[-1] * PART_LINK + [visual],
            linkPositions=[[0.0, 0.0, 0.0]] * links, linkOrientations=[[0, 0, 0, 1]] * links,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * links, linkInertialFrameOrientations=[[0, 0, 0, 1]] * links,
            linkParentIndices=list(range(links)),
            linkJointTypes=[client.JOINT_PRISMATIC] * PART_LINK + [client.JOINT_SPHERICAL],
            linkJointAxis=[[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
        )
        client.changeDynamics(self.part, PART_LINK, lateralFriction=0.8, spinningFriction=0.001, rollingFriction=0.0,
                              activationState=client.ACTIVATION_STATE_DISABLE_SLEEPING)
        # PyBullet gives every joint a default velocity motor: off, except the fit's own.
        for joint in (ACROSS_X, ACROSS_Y):
            client.setJointMotorControl2(self.part, joint, client.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0)
        client.setJointMotorControlMultiDof(self.part, PART_LINK, client.POSITION_CONTROL, targetPosition=[0, 0, 0, 1],
                                            positionGain=0.0, velocityGain=0.0, force=[0.0, 0.0, 0.0])
        self.engaged = True  # the axial motor is set before every substep, from the lift
        super().__init__(client, object_body=self.part, object_link=PART_LINK,
                         posed_bodies=[self.part, self.socket])

    # --- the fit ---------------------------------------------------------------------------------

    def lift(self) -> float:
        """Height (m) of the part above its rest pose in the socket: the axial joint."""
        return float(self.client.getJointState(self.part, AXIAL)[0])

    def before_substep(self) -> None:
        """Release the fit once past its engagement, else let the axial motor resist up to
        the profile's force at this lift."""
        lift, mechanics = self.lift(), self.task.mechanics
        if self.engaged and lift > mechanics.engagement_length:
            self.engaged = False
        force = mechanics.holding_force(lift) if self.engaged else 0.0
        self.client.setJointMotorControl2(self.part, AXIAL, self.client.VELOCITY_CONTROL, targetVelocity=0.0,
                                          force=force)

    def read_task_state(self) -> np.ndarray:
        """[engaged, axial / x / y positions, their velocities, the part's xyzw turn, its
        angular velocity]: everything the fit's next substep depends on."""
        client = self.client
        slides = client.getJointStates(self.part, [AXIAL, ACROSS_X, ACROSS_Y])
        turn, spin = client.getJointStateMultiDof(self.part, PART_LINK)[:2]
        return np.array([1.0 if self.engaged else 0.0, *(s[0] for s in slides), *(s[1] for s in slides), *turn, *spin])

    def write_task_state(self, values: np.ndarray) -> None:
        values = [float(v) for v in values]
        self.engaged = values[0] > 0.5
        for k, joint in enumerate((AXIAL, ACROSS_X, ACROSS_Y)):
            self.client.resetJointState(self.part, joint, values[1 + k], values[4 + k])
        self.client.resetJointStateMultiDof(self.part, PART_LINK, values[7:11], values[11:14])

    # --- episode ---------------------------------------------------------------------------------

    def socket_position(self) -> np.ndarray:
        return np.array(self.client.getBasePositionAndOrientation(self.socket)[0])

    def part_position(self) -> np.ndarray:
        """Origin of the part's frame (the centre of its lowest face)."""
        return frame_pose(self.client, self.part, self.part_link)[:3]

    def initialise(self, world: World, rng: np.random.Generator) -> None:
        r, g, client = self.task.randomisation, self.task.geometry, world.client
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
        clear = part_bottom - (self.socket_position()[2] + self.task.geometry.socket_top) >= CLEARANCE_HEIGHT
        return bool(not self.engaged and clear)


def _spec(task_id: str, max_steps: int) -> TaskSpec:
    return TaskSpec(task_id, "disassembly", action_dim=7, max_episode_steps=max_steps,
                    randomisation=RANDOMISATION, paper_demos=200,
                    workspace=Workspace((0.40, -0.10, 0.0), (0.61, 0.11, 0.15)))


def _barbed_spike() -> DisassemblyTask:
    # A 6 x 6 mm spike, 18 mm long, with a 9 x 9 x 4 mm barb, in an 11 x 11 mm hole.
    geometry = _barbed_geometry(stem=(0.006, 0.006, 0.018), barb=(0.009, 0.009, 0.004), hole=(0.011, 0.011),
                                mass=0.04)
    mechanics = FitMechanics(profile=((0.0, 15.0), (0.002, 25.0), (0.003, 0.0)))
    return DisassemblyTask(_spec("disassembly_barbed_spike", 150), geometry, mechanics)


def _barbed_flat() -> DisassemblyTask:
    # A 24 x 3 mm blade, 22 mm long, with a 26 x 4 x 4 mm barb, in a 27 x 6 mm slot.
    geometry = _barbed_geometry(stem=(0.024, 0.003, 0.022), barb=(0.026, 0.004, 0.004), hole=(0.027, 0.006),
                                mass=0.05)
    mechanics = FitMechanics(profile=((0.0, 12.0), (0.014, 12.0), (0.015, 0.0)))
    return DisassemblyTask(_spec("disassembly_barbed_flat", 200), geometry, mechanics)


def _lidded_loose() -> DisassemblyTask:
    mechanics = FitMechanics(profile=((0.0, 3.0), (0.003, 3.0), (0.004, 0.0)))
    return DisassemblyTask(_spec("disassembly_lidded_loose", 200), _lid_geometry(), mechanics)


TASKS = (_barbed_spike(), _barbed_flat(), _lidded_loose())
