"""Measurements of a disassembly fit from the contact solver's forces and the part's motion.

Shared by the disassembly tests and `benchmarks/bench_disassembly.py` (which also runs them
on the v1 fit). Every figure is measured along the socket axis (world z: sockets stand
upright) or across it, never read from the fit's own mechanism: the pull is what the
fingers' contacts exert on the part, sampled after every physics substep, because the
force of a stick-slip pull lives within a control step (the part breaks away, slides and
sticks again several times per step).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from cw_server.data.experts.disassembly import SPEEDS, DisassemblyExpert
from cw_server.env import ContactWorldEnv
from cw_server.sim.frames import frame_pose
from cw_server.sim.state import SimState

HOLD_OPEN = np.r_[np.zeros(6), -1.0]  # keep the hand where it is and open the gripper
SLID = 0.0002  # m of sideways travel that counts as sliding


@contextmanager
def before_each_substep(env: ContactWorldEnv, probe: Callable[[], None]) -> Iterator[None]:
    """Run `probe` before every physics substep (after the previous one), ahead of the
    task's own substep physics, while the block runs."""
    scene = env.world.scene  # the block must not rebuild the world (no reset inside it)
    task_hook = scene.before_substep

    def hook() -> None:
        probe()
        task_hook()

    scene.before_substep = hook  # type: ignore[method-assign]
    try:
        yield
    finally:
        scene.before_substep = task_hook  # type: ignore[method-assign]


def axial_pull(env: ContactWorldEnv) -> float:
    """Force (N, up positive) along the socket axis that the fingers' contacts exerted on the
    part in the last substep: their normal and friction forces."""
    force = 0.0
    for cp in env.world.client.getContactPoints(env.world.robot.body, env.world.scene.part):
        # getContactPoints(A, B): the normal follows the query order (from B to A), the
        # friction vectors the pair's own order, which for the fingers and the part puts
        # them on the part (a part held still in the air reads its weight: tested).
        force += -cp[9] * cp[7][2] + cp[10] * cp[11][2] + cp[12] * cp[13][2]
    return force


def axial_velocity(env: ContactWorldEnv) -> float:
    client, scene = env.world.client, env.world.scene
    if scene.part_link < 0:
        return float(client.getBaseVelocity(scene.part)[0][2])
    return float(client.getLinkState(scene.part, scene.part_link, computeLinkVelocity=1)[6][2])


@dataclass
class PullRecord:
    """A steady pull, sampled after every substep from the first pull step on."""

    lift: np.ndarray  # m
    pull: np.ndarray  # N along the axis
    acceleration: np.ndarray  # m/s^2 along the axis, over the substep
    engaged: np.ndarray  # whether the fit still held
    states: list[SimState]  # at the start of each recorded control step
    state_lifts: np.ndarray  # m: the lift in each of those states
    weight: float  # N: the part's weight, which the pull carries on top of the fit
    mass: float  # kg of the part

    @property
    def holding(self) -> np.ndarray:
        """What the pull held against (N): the pull less the force that accelerated the part,
        i.e. the fit's resistance (plus any wall friction) and the part's weight."""
        return self.pull - self.mass * self.acceleration

    def state_at(self, lift: float) -> SimState:
        """The recorded control-step state whose lift is closest to `lift`."""
        return self.states[int(np.argmin(np.abs(self.state_lifts - lift)))]


def record_pull(env: ContactWorldEnv, seed: int, pull_speed: float, beyond: float = 0.006) -> PullRecord:
    """Grasp with the clean expert and pull at `pull_speed` (action units, 0.1 = 1 mm per
    step) until the part is `beyond` past the engagement length."""
    env.reset(seed=seed)
    task, scene = env.task, env.world.scene
    expert = DisassemblyExpert(task, dataclasses.replace(SPEEDS[task.spec.task_id], pull=pull_speed))
    expert.reset(env.world, np.random.default_rng(seed))
    weight, dt = task.geometry.part_mass * 9.81, env.world.physics.physics_dt
    lifts, pulls, accelerations, engaged, states, state_lifts = [], [], [], [], [], []
    pulling, substep, previous = False, 0, 0.0

    def sample() -> None:
        nonlocal substep, previous
        velocity = axial_velocity(env)
        if pulling and substep > 0:  # the first substep of a step starts without contacts
            lifts.append(scene.lift())
            pulls.append(axial_pull(env))
            accelerations.append((velocity - previous) / dt)
            engaged.append(scene.engaged)
        previous, substep = velocity, substep + 1

    with before_each_substep(env, sample):
        for _ in range(task.spec.max_episode_steps):
            state, lift, action = env.get_state(), scene.lift(), expert.act(env.world)
            pulling, substep = expert.phase in ("pull", "lift"), 0
            env.step(action)
            if pulling:
                states.append(state)
                state_lifts.append(lift)
                sample()  # after the last substep
            if scene.lift() > task.mechanics.engagement_length + beyond:
                break
    return PullRecord(np.array(lifts), np.array(pulls), np.array(accelerations),
                      np.array(engaged), states, np.array(state_lifts), weight, task.geometry.part_mass)


def spring_back(env: ContactWorldEnv, state: SimState, steps: int = 10) -> float:
    """Restore `state` (the part held mid-pull), open the gripper with the hand kept still,
    and return how far (m) the part then moved back towards its seat (negative: it rose)."""
    env.reset(options={"state": state})
    scene = env.world.scene
    before = scene.lift()
    for _ in range(steps):
        env.step(HOLD_OPEN)
    return before - scene.lift()


def sideways_travel(env: ContactWorldEnv, seed: int, force: float, steps: int = 2) -> float:
    """From the seated start of episode `seed` (the hand well above the part), push the part
    across the socket axis (+y) with `force` (N) for `steps` control steps, at the height of
    its seat (so the push and the seat's friction make no tipping moment); returns how far
    (m) it slid sideways."""
    env.reset(seed=seed)
    geometry, scene, client = env.task.geometry, env.world.scene, env.world.client
    seat = geometry.socket_top - geometry.seat_height  # seat plane, in the part frame
    start = frame_pose(client, scene.part, scene.part_link)[:3]

    def push() -> None:
        origin = frame_pose(client, scene.part, scene.part_link)[:3]
        client.applyExternalForce(scene.part, scene.part_link, [0.0, force, 0.0], (origin + [0.0, 0.0, seat]).tolist(),
                                  client.WORLD_FRAME)

    with before_each_substep(env, push):
        for _ in range(steps):
            env.step(HOLD_OPEN)
    return float(np.linalg.norm(frame_pose(client, scene.part, scene.part_link)[:2] - start[:2]))


def sideways_breakaway(env: ContactWorldEnv, seed: int, forces: np.ndarray) -> float:
    """The smallest of the increasing `forces` (N) that slides the seated part sideways
    (inf if none does)."""
    for force in forces:
        if sideways_travel(env, seed, float(force)) > SLID:
            return float(force)
    return float("inf")


def seat_friction(env: ContactWorldEnv) -> float:
    """Coulomb friction (N) of the part resting on its seat: Bullet combines the two
    bodies' friction coefficients by their product, and the seat carries the weight."""
    client, scene = env.world.client, env.world.scene
    mu = client.getDynamicsInfo(scene.part, scene.part_link)[1] * client.getDynamicsInfo(scene.socket, -1)[1]
    return mu * env.task.geometry.part_mass * 9.81


def resisted_span(record: PullRecord) -> float:
    """Lift range (m) over which the pull exceeded half of its peak."""
    strong = record.pull > 0.5 * record.pull.max()
    return float(record.lift[strong].max() - record.lift[strong].min())


def profile_peaks(record: PullRecord, edges: np.ndarray) -> np.ndarray:
    """Largest `holding` force (N) in each lift bin [edges[i], edges[i+1]) (nan where the
    part never was): the force it took to move the part through that bin."""
    peaks = np.full(len(edges) - 1, np.nan)
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        inside = (record.lift >= lo) & (record.lift < hi)
        if inside.any():
            peaks[i] = record.holding[inside].max()
    return peaks
