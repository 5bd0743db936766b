"""The force field's shear is the friction on the pad: against the solver, and against weight.

Two truths. PyBullet's solver, read here from its contact points on each gel link (the issue
asks for this comparison; the field is built from the same numbers, so it checks the sign,
the frame, the projection, the pad and the restore path rather than the physics). And one
that is not the solver's own report: an object held still in free space is carried by
friction alone, so the two pads' shears, rotated to the world, must add up to its weight
(m g from its dynamics info), pointing down. And the arm's own equation of motion: under
the impedance drive the joint torques are known, so the contact force on the hand follows
from the joint accelerations, whichever body Bullet lists first and whichever way the gel
slides or sticks (the case once taken for a sign error: benchmarks/RESULTS.md, "Tactile
shear v4").
"""
from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from cw_client.shared.modalities import FINGERS, tactile_force_field_key
from cw_server import make_env
from cw_server.data.demonstration import expert_until_gripped
from cw_server.env import ContactWorldEnv
from cw_server.sim.frames import frame_pose, rotation_matrix
from cw_server.sim.state import SimState
from cw_server.tasks.registry import make_task
from tests.sim.conftest import GRIP, expert_grasp

FIELDS = tuple(tactile_force_field_key(finger) for finger in FINGERS)
TASKS = ("insertion_usb", "insertion_power", "disassembly_barbed_spike", "screwing_nut", "exploration_sorting_normal")
RATIO_BOUND = 0.25  # |field total - truth| / |truth|
MIN_COSINE = 0.9


def _still(env) -> np.ndarray:
    """No motion; a 7th entry (gripper) keeps the grasp's command."""
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[6:] = env.world.controller.gripper_command
    return action


def _up(env) -> np.ndarray:
    """1 cm up, keeping the grasp."""
    action = _still(env)
    action[2] = 1.0
    return action


def _sensor_rotation(env, finger: str) -> np.ndarray:
    world = env.world
    return rotation_matrix(frame_pose(world.client, world.robot.body, world.robot.fingers[finger].gel_camera))


def _solver_friction(env, finger: str) -> np.ndarray:
    """(2,) friction on the gel in the sensor plane, from the solver's contact points. Bullet
    reports the lateral friction as the force on its manifold's first body, which only an
    unfiltered query keeps first (a filtered one swaps the normal but not the friction)."""
    world = env.world
    gel = (world.robot.body, world.robot.fingers[finger].gel)
    on_gel = np.zeros(3)
    for c in world.client.getContactPoints():
        friction = c[10] * np.array(c[11]) + c[12] * np.array(c[13])
        on_gel += friction if (c[1], c[3]) == gel else -friction if (c[2], c[4]) == gel else 0.0
    return on_gel @ _sensor_rotation(env, finger)[:, :2]


def _assert_shear_is_the_solver_friction(env, obs) -> None:
    for finger, key in zip(FINGERS, FIELDS, strict=True):
        truth = _solver_friction(env, finger)
        total = obs[key][..., 1:].astype(float).sum(axis=(0, 1))
        assert np.linalg.norm(truth) > 0.05, (finger, truth)  # something to compare
        assert np.linalg.norm(total - truth) <= RATIO_BOUND * np.linalg.norm(truth), (finger, total, truth)
        cosine = total @ truth / (np.linalg.norm(total) * np.linalg.norm(truth))
        assert cosine >= MIN_COSINE, (finger, cosine)


def _object_frame(env) -> tuple[int, int]:
    return env.scene.object_body, env.scene.object_link


def _gel_slip(env, finger: str, start: np.ndarray, start_object: np.ndarray) -> float:
    """m the gel moved over the object since (start, start_object) poses."""
    world = env.world
    body, link = _object_frame(env)
    gel = frame_pose(world.client, world.robot.body, world.robot.fingers[finger].gel)
    obj = frame_pose(world.client, body, link)
    then = (start[:3] - start_object[:3]) @ rotation_matrix(start_object)
    now = (gel[:3] - obj[:3]) @ rotation_matrix(obj)
    return float(np.linalg.norm(now - then))


@pytest.mark.parametrize("task_id", TASKS)
def test_in_a_static_grasp_the_shear_is_the_solver_friction(task_id):
    env, _ = expert_grasp(task_id, FIELDS)
    try:
        obs = None
        for _ in range(2):
            obs, *_ = env.step(_still(env))
        _assert_shear_is_the_solver_friction(env, obs)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", TASKS)
def test_with_the_object_pinned_and_the_hand_pulled_the_shear_is_the_sliding_friction(task_id):
    env, _ = expert_grasp(task_id, FIELDS)
    try:
        world, client = env.world, env.world.client
        body, link = _object_frame(env)
        pose = frame_pose(client, body, link)
        _pin(client, body, link)
        gel = frame_pose(client, world.robot.body, world.robot.fingers["right"].gel)
        obs, *_ = env.step(_up(env))
        assert _gel_slip(env, "right", gel, pose) > 0.002, "the gel must slide over the pinned object"
        _assert_shear_is_the_solver_friction(env, obs)
        for key in FIELDS:  # and no taxel outside the Coulomb cone of the touched link
            field = obs[key].astype(float)
            mu = client.getDynamicsInfo(body, link)[1] * client.getDynamicsInfo(
                world.robot.body, world.robot.fingers[FINGERS[0]].gel)[1]
            assert (np.linalg.norm(field[..., 1:], axis=-1) <= mu * field[..., 0] * (1 + 1e-5) + 1e-7).all(), key
    finally:
        env.close()


def _world_shear(env, obs) -> np.ndarray:
    """(3,) both pads' total shear, rotated from each sensor frame to the world."""
    return sum((_sensor_rotation(env, finger)[:, :2] @ obs[key][..., 1:].astype(float).sum(axis=(0, 1))
                for finger, key in zip(FINGERS, FIELDS, strict=True)), np.zeros(3))


def _object_velocity(env) -> np.ndarray:
    body, link = _object_frame(env)
    client = env.world.client
    if link == -1:
        return np.array(client.getBaseVelocity(body)[0])
    return np.array(client.getLinkState(body, link, computeLinkVelocity=True)[6])


def _carried_only_by_the_gels(env) -> bool:
    world = env.world
    body, link = _object_frame(env)
    gels = {world.robot.fingers[finger].gel for finger in FINGERS}
    contacts = world.client.getContactPoints(bodyA=body, linkIndexA=link)
    return bool(contacts) and all(c[2] == world.robot.body and c[4] in gels for c in contacts)


@pytest.mark.parametrize("task_id", ("insertion_usb", "exploration_sorting_normal"))
def test_an_object_held_still_in_free_space_hangs_its_weight_on_the_shear(task_id):
    env, _ = expert_grasp(task_id, FIELDS)
    try:
        for _ in range(3):
            env.step(_up(env))
        assert _carried_only_by_the_gels(env), "lifted clear: only the gels touch the object"
        obs = None
        for _ in range(6):  # the lift's swing settles: at rest, friction carries weight alone
            obs, *_ = env.step(_still(env))
        body, link = _object_frame(env)
        assert np.linalg.norm(_object_velocity(env)) < 0.005, "the object must be at rest"
        weight = env.world.client.getDynamicsInfo(body, link)[0] * 9.81
        shear = _world_shear(env, obs)
        assert np.linalg.norm(shear - np.array([0.0, 0.0, -weight])) <= RATIO_BOUND * weight, (shear, weight)
    finally:
        env.close()


def test_a_restored_grasp_renders_the_shear_it_was_taken_with():
    env, _ = expert_grasp("insertion_usb", FIELDS)
    try:
        obs, *_ = env.step(_still(env))
        assert np.abs(obs[FIELDS[0]][..., 1:]).sum() > 0.1, "a grasp holding the plug shears"
        restored, _ = env.reset(options={"state": env.get_state()})
        for key in FIELDS:
            np.testing.assert_array_equal(restored[key], obs[key], err_msg=key)
    finally:
        env.close()


def test_a_state_vector_of_the_v3_layout_loads_with_zero_pad_friction():
    env = make_env("insertion_usb", seed=0)
    try:
        env.reset()
        env.step(_still(env))
        state = env.get_state()
        assert np.abs(state.pad_frictions).sum() > 0.0
        names = [f.name for f in fields(state) if f.name != "pad_frictions"]
        v3 = np.concatenate([np.ravel(getattr(state, name)) for name in names])
        loaded = SimState.from_vector(v3, like=state)
        assert not loaded.pad_frictions.any() and loaded.pad_frictions.shape == (2, 3)
        np.testing.assert_array_equal(loaded.pad_forces, state.pad_forces)
        np.testing.assert_array_equal(loaded.ee_pose, state.ee_pose)
        with pytest.raises(ValueError):
            SimState.from_vector(v3[:-1], like=state)
    finally:
        env.close()


class _ArmEquationOfMotion:
    """The contact force on the robot in the last substep, from its equation of motion alone:
    M(q) qdd + c(q, qd) + g(q) = tau + J^T W, so the arm joints' torque that the contacts
    supplied is PyBullet's inverse dynamics at the measured (qd' - qd) / dt minus the torques
    the impedance drive commanded (recorded as they are sent), and W, the wrench at the grasp
    frame, is its least-squares solution (7 joints, 6 unknowns). Every contact on the hand
    and fingers acts through the arm joints this way; the finger motors and their gear
    constraint act on the finger joints only. Nothing here reads a contact point."""

    def __init__(self, world) -> None:
        self.world, client, robot = world, world.client, world.robot
        self.joints = robot.movable_joints
        self.arm = [self.joints.index(joint) for joint in robot.arm_joints]
        self.dt = world.physics.control_dt / world.physics.substeps
        self.torques = np.zeros(len(self.joints))
        send = client.setJointMotorControlArray

        def recording(body, joints, mode, *args, **kwargs):
            if body == robot.body and mode == client.TORQUE_CONTROL:
                for joint, torque in zip(joints, kwargs["forces"], strict=True):
                    self.torques[self.joints.index(joint)] = torque
            return send(body, joints, mode, *args, **kwargs)

        client.setJointMotorControlArray = recording  # a spy on this test's own world
        drive = world.controller.drive
        drive_substep = drive.before_substep

        def before_substep() -> None:
            drive_substep()
            self.q, self.qd = self._joint_state()

        drive.before_substep = before_substep

    def _joint_state(self) -> tuple[list[float], np.ndarray]:
        states = self.world.client.getJointStates(self.world.robot.body, self.joints)
        return [s[0] for s in states], np.array([s[1] for s in states])

    def contact_force(self) -> np.ndarray:
        """(3,) world-frame contact force on the robot in the substep just run."""
        client, robot = self.world.client, self.world.robot
        _, qd_after = self._joint_state()
        qdd = (qd_after - self.qd) / self.dt
        inverse = np.array(client.calculateInverseDynamics(robot.body, self.q, self.qd.tolist(), qdd.tolist()))
        from_contacts = (inverse - self.torques)[self.arm]
        zeros = [0.0] * len(self.q)
        linear, angular = client.calculateJacobian(robot.body, robot.ee_link, [0.0, 0.0, 0.0], self.q, zeros, zeros)
        jacobian = np.vstack([np.asarray(linear), np.asarray(angular)])[:, self.arm]
        wrench, *_ = np.linalg.lstsq(jacobian.T, from_contacts, rcond=None)
        assert np.linalg.norm(jacobian.T @ wrench - from_contacts) < 0.05, "not a wrench at the hand"
        return wrench[:3]


def _pin(client, body: int, link: int) -> int:
    """Hold the object's frame where it is with a fixed constraint of up to 1 kN."""
    pose = frame_pose(client, body, link)
    pin = client.createConstraint(body, link, -1, -1, client.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                  pose[:3].tolist(), childFrameOrientation=pose[3:].tolist())
    client.changeConstraint(pin, maxForce=1000)
    return pin


def _impedance_grasp(task_id: str):
    """The task's expert grasp with the arm on the impedance drive (known joint torques)."""
    base = make_task(task_id)
    spec = replace(base.spec, arm_drive="impedance", arm_force_limit=base.spec.arm_force_limit or 25.0)
    env = ContactWorldEnv(replace(base, spec=spec), (), seed=0)
    env.reset()
    try:
        expert_until_gripped(env, GRIP)
    except RuntimeError:
        env.close()
        raise
    return env


def _gel_contacts(world, body: int) -> tuple[np.ndarray, set[str]]:
    """(3,) sum of the normal forces on the robot, and whether the gel is Bullet's first or
    second body; asserts that the robot touches nothing but `body`, and only with its gels."""
    robot = world.robot.body
    gels = {finger.gel for finger in world.robot.fingers.values()}
    normals, order = np.zeros(3), set()
    for c in world.client.getContactPoints(bodyA=robot):
        assert c[2] == body and c[3] in gels, ("robot contact besides the gels", c[2], c[3])
    for c in world.client.getContactPoints():
        normal = c[9] * np.array(c[7])  # contactNormalOnB points from B to A: the force on A
        if c[1] == robot:
            normals, order = normals + normal, order | {"gel first"}
        elif c[2] == robot:
            normals, order = normals - normal, order | {"gel second"}
    return normals, order


EOM_TOLERANCE = 0.5  # N; measured at most 0.07 N against frictions of up to 79 N


@pytest.mark.parametrize(("task_id", "order"), (("insertion_usb", "gel second"),
                                                ("exploration_sorting_normal", "gel first")))
def test_with_the_object_pinned_the_pad_friction_is_the_force_the_arms_equation_of_motion_measures(task_id, order):
    """Per substep, hand pulled up then pushed down against a pinned object: while the gels
    slide (kinetic) and once the hand has stopped on them (static). The case that looked
    wrong: a plug-first (gel second) manifold, stuck, reporting friction UP on the gels while
    the hand was being commanded up; the arm was in fact pushing down towards a target its
    leash had left below the hand."""
    env = _impedance_grasp(task_id)
    try:
        world, client = env.world, env.world.client
        body, link = _object_frame(env)
        _pin(client, body, link)
        arm = _ArmEquationOfMotion(world)
        gel = world.robot.fingers["right"].gel
        seen = set()

        def check() -> None:
            measured = arm.contact_force()
            normals, orders = _gel_contacts(world, body)
            world._measure_pad_forces()
            friction = world.pad_frictions.sum(axis=0)
            assert orders <= {order}, orders
            assert np.linalg.norm(normals + friction - measured) <= EOM_TOLERANCE, (measured, normals, friction)
            if abs(friction[2]) > 2.0:
                speed = np.linalg.norm(client.getLinkState(world.robot.body, gel, computeLinkVelocity=True)[6])
                state = "kinetic" if speed > 2e-3 else "static" if speed < 1e-3 else "creeping"
                seen.add((state, "up" if friction[2] > 0 else "down"))

        for direction in (1.0, -1.0):
            world.controller.sync_target_to_robot()
            action = _still(env)
            action[2] = direction
            for _ in range(2):
                world.step(action, check)
        expected = {("kinetic", "up"), ("kinetic", "down")}
        if order == "gel second":  # the plug grip settles; the light sorting block creeps
            expected |= {("static", "up"), ("static", "down")}
        assert expected <= seen, seen
    finally:
        env.close()
