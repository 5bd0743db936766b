"""Screwing: turn a part on a thread (bulb, nut) or a handwheel on its stem (valve).

Each task is one articulated body: a fixed base (lamp socket, bolt, valve pedestal), a
massless slider on a prismatic joint along the thread axis and the part on a continuous
revolute joint carried by the slider. Both joints point down (-z), so a positive angle is
a clockwise turn seen from above and a positive slide is a descent.

* Friction (stiction): the revolute joint has a velocity motor at target 0 whose force
  cap is the friction torque, so the part keeps any angle it is left at and turns only
  while something applies more than that torque.
* Thread: a gear constraint between the two joints does not hold under load; instead the
  prismatic joint has a stiff position motor whose target, re-set at the start of every
  control step (`ScrewingScene.before_step`), is `pitch * angle / (2 pi)`. Within a control
  step the wrist turns at most 0.05 rad, i.e. the target lags by under 0.03 mm.
* The part is link `PART_LINK` of the body (`Scene.object_link`): success and the goal
  poses are measured on it. Joint positions, velocities and the slider's motor target are
  the task state.

All geometry is box primitives (the tactile sensor sees only boxes): round parts are prisms
of rotated boxes. The parallel-jaw grasp on a prism's flats transmits torque by contact
normals, and the wrist's 210 deg of travel forces regrasps for the bulb and the nut:
grasp, twist, release, twist back, regrasp on the next pair of flats.

Completion: the part's angle reaches the target (nut 1.5 turns, bulb 1.75 turns, valve
180 deg counter-clockwise); the slide then follows within `THREAD_TOLERANCE`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_server.sim.frames import frame_pose
from cw_server.sim.shapes import Box, box_about_z, compound_shapes
from cw_server.sim.view import TaskView
from cw_server.sim.world import TABLE_TOP_Z, World
from cw_server.tasks.base import Task, TaskScene, TaskSpec, Workspace, hand_down, start_open_handed

SLIDER_JOINT, PART_LINK = 0, 1  # joint index = index of the link it moves
THREAD_TOLERANCE = 0.0003  # m between the slide and pitch * angle / (2 pi) in `thread_error`
SLIDER_FORCE = 500.0  # N: the thread's axial stiffness cap (far above grasp and weight)
SLIDER_GAIN = 0.5
MAX_PART_SPEED = 1e4  # rad/s
BASE_RGBA = (0.45, 0.47, 0.5, 1.0)


def polygon_prism(across_flats: float, height: float, sides: int, z_center: float = 0.0,
                  yaw: float = 0.0) -> list[Box]:
    """A regular prism with an even number of `sides` as sides/2 boxes rotated about z;
    the first box's flats face +-x (rotated by `yaw`)."""
    side_length = across_flats * np.tan(np.pi / sides)
    return [box_about_z((across_flats, side_length, height), (0.0, 0.0, z_center), yaw + k * 2 * np.pi / sides)
            for k in range(sides // 2)]


def ring(radius: float, width: float, height: float, sides: int, z_center: float) -> list[Box]:
    """A polygonal ring of `sides` boxes, centre line at `radius` (apothem)."""
    length = 2 * (radius + width / 2) * np.tan(np.pi / sides)
    boxes = []
    for k in range(sides):
        angle = k * 2 * np.pi / sides
        centre = (radius * np.cos(angle), radius * np.sin(angle), z_center)
        boxes.append(box_about_z((width, length, height), centre, angle))
    return boxes


@dataclass(frozen=True)
class ScrewGeometry:
    """Base and part in their own frames.

    The base frame sits on the table top at `position`; the part frame (on the thread
    axis) starts `part_height` above it and slides down along the thread. `grasp_height`
    is where the fingertips' centre goes, in the part frame; `grasp_width` the part's
    width across the gripped flats (or the spoke's width for the valve).
    """

    base_boxes: tuple[Box, ...]
    part_boxes: tuple[Box, ...]
    part_height: float
    grasp_height: float
    grasp_width: float
    part_mass: float
    rgba: tuple[float, float, float, float]
    position: tuple[float, float] = (0.5, 0.0)
    grasp_radius: float = 0.0  # m from the axis (valve spoke); 0: on the axis
    symmetry: float = 2 * np.pi  # rad: grasp-equivalent rotation (60 deg for a hex nut)
    friction: float = 0.9  # lateral friction of the part's faces


@dataclass(frozen=True)
class ScrewMechanics:
    pitch: float  # m of descent per clockwise turn (0: no thread, e.g. a valve on a fixed stem)
    friction_torque: float  # N m of stiction on the revolute joint
    target_angle: float  # rad (signed: + clockwise from above, the joint's positive sense)
    start_yaw: float  # rad: world yaw of the hand at the start (fingers close along (sin, -cos))
    start_clearance: float = 0.04  # m of the grasp point above its grasp height at the start


@dataclass(frozen=True)
class ScrewingTask(Task):
    geometry: ScrewGeometry
    mechanics: ScrewMechanics

    def build_scene(self, client: BulletClient) -> ScrewingScene:
        return ScrewingScene(client, self)

    def grasp_pose(self, part_angle: float, hand_yaw: float | None = None,
                   clearance: float = 0.0) -> tuple[np.ndarray, float]:
        """Grasp point and hand yaw for the part at `part_angle` on the nominal thread (the
        hand yaw defaults to the start yaw turned with the part)."""
        g, m = self.geometry, self.mechanics
        axis = np.array([g.position[0], g.position[1],
                         TABLE_TOP_Z + g.part_height - m.pitch * part_angle / (2 * np.pi)])
        yaw = m.start_yaw - part_angle if hand_yaw is None else hand_yaw
        phi = m.start_yaw - part_angle  # the spoke's radial direction turns with the part
        point = axis + np.array([g.grasp_radius * np.cos(phi), g.grasp_radius * np.sin(phi),
                                 g.grasp_height + clearance])
        return point, yaw


class ScrewingScene(TaskScene):
    """The threaded body of one world and its slider's motor target."""

    def __init__(self, client: BulletClient, task: ScrewingTask) -> None:
        g = task.geometry
        self.task = task
        base_collision, base_visual = compound_shapes(client, list(g.base_boxes), BASE_RGBA)
        part_collision, part_visual = compound_shapes(client, list(g.part_boxes), g.rgba)
        down = [0.0, 0.0, -1.0]
        self.body = client.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=base_collision, baseVisualShapeIndex=base_visual,
            basePosition=[g.position[0], g.position[1], TABLE_TOP_Z], baseOrientation=[0, 0, 0, 1],
            linkMasses=[0.01, g.part_mass], linkCollisionShapeIndices=[-1, part_collision],
            linkVisualShapeIndices=[-1, part_visual],
            linkPositions=[[0.0, 0.0, g.part_height], [0.0, 0.0, 0.0]], linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * 2, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 1], linkJointTypes=[client.JOINT_PRISMATIC, client.JOINT_REVOLUTE],
            linkJointAxis=[down, down],
        )
        for link in (-1, SLIDER_JOINT, PART_LINK):
            client.changeDynamics(self.body, link, lateralFriction=g.friction, spinningFriction=0.001,
                                  rollingFriction=0.0, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                                  activationState=client.ACTIVATION_STATE_DISABLE_SLEEPING)
        # PyBullet clamps joint speeds to 100 rad/s by default; for a 30 g nut one substep of
        # stiction can take more than that out, so the clamp would hide any breakaway.
        client.changeDynamics(self.body, PART_LINK, maxJointVelocity=MAX_PART_SPEED)
        client.setJointMotorControl2(self.body, PART_LINK, client.VELOCITY_CONTROL, targetVelocity=0.0,
                                     force=task.mechanics.friction_torque)
        super().__init__(client, object_body=self.body, object_link=PART_LINK, posed_bodies=[self.body])
        self.slide_target = 0.0
        self._command_slider()

    # --- the thread ------------------------------------------------------------------------------

    def _command_slider(self) -> None:
        self.client.setJointMotorControl2(
            self.body, SLIDER_JOINT, self.client.POSITION_CONTROL, targetPosition=self.slide_target,
            targetVelocity=0.0, force=SLIDER_FORCE, positionGain=SLIDER_GAIN, velocityGain=1.0)

    def before_step(self) -> None:
        """The thread: drive the slide to pitch * angle / (2 pi) for this control step."""
        self.slide_target = self.task.mechanics.pitch * self.angle() / (2 * np.pi)
        self._command_slider()

    def read_task_state(self) -> np.ndarray:
        slide, part = self.client.getJointStates(self.body, [SLIDER_JOINT, PART_LINK])
        return np.array([slide[0], slide[1], part[0], part[1], self.slide_target])

    def write_task_state(self, values: np.ndarray) -> None:
        slide, slide_velocity, angle, angular_velocity, target = map(float, values)
        self.client.resetJointState(self.body, SLIDER_JOINT, slide, slide_velocity)
        self.client.resetJointState(self.body, PART_LINK, angle, angular_velocity)
        self.slide_target = target
        self._command_slider()

    # --- readings (privileged) -------------------------------------------------------------------

    def angle(self) -> float:
        """Part angle (rad, + clockwise from above) since the start."""
        return float(self.client.getJointState(self.body, PART_LINK)[0])

    def slide(self) -> float:
        """Descent (m) of the part along the thread since the start."""
        return float(self.client.getJointState(self.body, SLIDER_JOINT)[0])

    def thread_error(self) -> float:
        """How far (m) the slide is from where the thread puts it for the current angle."""
        return abs(self.slide() - self.task.mechanics.pitch * self.angle() / (2 * np.pi))

    def progress(self) -> float:
        """Fraction of the target rotation done."""
        return self.angle() / self.task.mechanics.target_angle

    def axis_position(self) -> np.ndarray:
        """World position of the part frame (on the thread axis)."""
        return frame_pose(self.client, self.body, PART_LINK)[:3]

    # --- episode ---------------------------------------------------------------------------------

    def initialise(self, world: World, rng: np.random.Generator) -> None:
        """The hand above the grasp point, open, fingers across the gripped flats (no
        randomisation, as in the paper)."""
        point, yaw = self.task.grasp_pose(0.0, clearance=self.task.mechanics.start_clearance)
        start_open_handed(world, point, hand_down(world.client, yaw))

    def completed(self, world: World) -> bool:
        """Turned by the target angle (in the target's sense)."""
        return bool(self.progress() >= 1.0)


# --- the three tasks -----------------------------------------------------------------------------

BRASS = (0.78, 0.66, 0.35, 1.0)
STEEL = (0.62, 0.64, 0.68, 1.0)
GLASS = (0.92, 0.92, 0.85, 1.0)
RED = (0.75, 0.12, 0.1, 1.0)


def _nut() -> ScrewingTask:
    spec = TaskSpec("screwing_nut", "screwing", action_dim=7, max_episode_steps=900, randomisation="none",
                    paper_demos=101, workspace=Workspace((0.43, -0.06, 0.0), (0.57, 0.06, 0.14)))
    # M16 nut: 24 mm across flats, 13 mm high, 2 mm pitch, starting 30 mm up a bolt that
    # stands on a 60 x 60 x 8 mm plate and shows 6 mm above the nut.
    plate, shaft_bottom, nut_bottom, nut_height = 0.008, 0.008, 0.038, 0.013
    shaft_top = nut_bottom + nut_height + 0.006
    base = [box_about_z((0.06, 0.06, plate), (0.0, 0.0, plate / 2))]
    base += polygon_prism(0.016, shaft_top - shaft_bottom, 8, (shaft_top + shaft_bottom) / 2)
    geometry = ScrewGeometry(
        base_boxes=tuple(base), part_boxes=tuple(polygon_prism(0.024, nut_height, 6, nut_height / 2)),
        part_height=nut_bottom, grasp_height=nut_height / 2, grasp_width=0.024, part_mass=0.03, rgba=STEEL,
        symmetry=np.pi / 3)
    mechanics = ScrewMechanics(pitch=0.002, friction_torque=0.25, target_angle=3 * np.pi,
                               start_yaw=np.deg2rad(90.0))
    return ScrewingTask(spec, geometry, mechanics)


def _bulb() -> ScrewingTask:
    spec = TaskSpec("screwing_bulb", "screwing", action_dim=7, max_episode_steps=1000, randomisation="none",
                    paper_demos=100, workspace=Workspace((0.44, -0.06, 0.02), (0.57, 0.06, 0.18)))
    # E26 bulb: an octagonal glass 50 mm across flats and 55 mm high on a 30 mm neck above
    # a 26 mm screw base (E26 pitch 3.6 mm) engaged in a 40 x 40 mm lamp socket.
    socket_height, wall = 0.035, 0.006
    base = [box_about_z((0.052, 0.052, 0.006), (0.0, 0.0, 0.003))]
    for k in range(4):  # socket walls around a 28 x 28 mm bore
        angle = k * np.pi / 2
        base.append(box_about_z((wall, 0.028 + 2 * wall, socket_height - 0.006),
                                ((0.014 + wall / 2) * np.cos(angle), (0.014 + wall / 2) * np.sin(angle),
                                 0.006 + (socket_height - 0.006) / 2), angle))
    screw_height, neck_height, glass_height = 0.022, 0.012, 0.055
    part = polygon_prism(0.026, screw_height, 8, screw_height / 2)
    part += polygon_prism(0.032, neck_height, 8, screw_height + neck_height / 2)
    glass_center = screw_height + neck_height + glass_height / 2
    part += [replace(b, rgba=GLASS) for b in polygon_prism(0.05, glass_height, 8, glass_center)]
    geometry = ScrewGeometry(
        base_boxes=tuple(base), part_boxes=tuple(part), part_height=socket_height - screw_height + 0.009,
        grasp_height=glass_center, grasp_width=0.05, part_mass=0.05, rgba=BRASS, symmetry=np.pi / 4)
    mechanics = ScrewMechanics(pitch=0.0036, friction_torque=0.2, target_angle=3.5 * np.pi,
                               start_yaw=np.deg2rad(90.0))
    return ScrewingTask(spec, geometry, mechanics)


def _valve() -> ScrewingTask:
    spec = TaskSpec("screwing_valve", "screwing", action_dim=7, max_episode_steps=400, randomisation="none",
                    paper_demos=102, workspace=Workspace((0.44, -0.10, 0.04), (0.60, 0.10, 0.19)),
                    view=TaskView(centre=(0.5, 0.0, 0.07), half_size=(0.1, 0.1, 0.075)))
    # A 160 mm handwheel (hub, four spokes, octagonal rim, a red knob marking the angle) on
    # a 30 x 30 mm pedestal 90 mm high; opened by half a turn counter-clockwise, gripped by
    # a spoke 42 mm from the axis.
    pedestal = 0.09
    base = [box_about_z((0.08, 0.08, 0.01), (0.0, 0.0, 0.005)), box_about_z((0.03, 0.03, pedestal - 0.01),
                                                                (0.0, 0.0, 0.01 + (pedestal - 0.01) / 2))]
    spoke_height, rim_radius, rim_width = 0.01, 0.075, 0.012
    part = polygon_prism(0.032, 0.02, 8, 0.01)
    for angle in (np.pi / 2, 0.0):  # two full-diameter bars make the four spokes; one points along -y
        part.append(box_about_z((2 * rim_radius, 0.012, spoke_height), (0.0, 0.0, spoke_height / 2 + 0.002), angle))
    part += ring(rim_radius, rim_width, 0.012, 8, 0.008)
    part.append(box_about_z((0.014, 0.014, 0.02), (0.0, rim_radius, 0.014 + 0.01), 0.0, RED))
    geometry = ScrewGeometry(
        base_boxes=tuple(base), part_boxes=tuple(part), part_height=pedestal, grasp_height=spoke_height / 2 + 0.002,
        grasp_width=0.012, part_mass=0.3, rgba=STEEL, grasp_radius=0.042, friction=0.9)
    mechanics = ScrewMechanics(pitch=0.0, friction_torque=0.6, target_angle=-np.pi, start_yaw=np.deg2rad(-90.0))
    return ScrewingTask(spec, geometry, mechanics)


TASKS = (_bulb(), _nut(), _valve())
