"""Baseline policies that every score is read against: a planner that does not beat them
has learnt nothing about the task, and one that nears `replay` has little left to learn.

A baseline is `make(pair, initial, goal_obs, rng) -> policy(t, obs, state) -> action` plus
the observations it needs (`modalities`) and whether it reads the live simulator state
(`reads_state`: then `state` is the environment's SimState before each step, otherwise
None and never read). The server plays it like any action stream
(`cw_server.eval.players.BaselinePlayer`), from the same pair restore, with the same
episode record and metrics; a baseline without modalities is played in a physics-only
environment, so it renders nothing and costs physics alone.

* `zero`: all zeros. In the 7-D tasks the gripper entry 0 is a command, not "no change":
  it sets each finger to 20 mm (half open), so zero actions let go of a grasped part.
* `hold`: zero motion and the gripper command the pair started with: the arm stays where
  it is and a grasp stays a grasp, the fairest "do nothing".
* `random`: uniform in [-1, 1] per entry, seeded.
* `centroid`: a visual servo on the point cloud alone: it moves the end effector by the
  difference between the goal's and the current cloud's centroids and keeps the gripper,
  using nothing but the observations and the goal observation (what any submission sees).
  Where an offset's goal is mostly "the hand and its part a few centimetres away", this
  simple rule solves many pairs: a world model must beat it to show it models contact.
* `reach`: a privileged oracle that reads the live simulator state and the pair's goal
  state and drives the hand straight to the goal's end-effector pose, with no model of
  what it touches (`cw_server.data.difficulty.reach_action`: translation
  clip((goal - current ee position) / 1 cm), rotation the rotation vector of goal *
  current^-1 over 0.05 rad, clipped, and in the 7-D tasks the goal's gripper command).
  The pairs it fails are the benchmark's `contact` pairs; like `replay` it exists only
  server-side, since it reads states no submission sees.
* `replay`: the pair's held-out actions, replayed from its start: the upper bound (replay
  reaches every goal by construction). The actions never leave the server; this exists
  only as a named baseline scored server-side.
"""
from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cw_client.shared.modalities import POINTCLOUD
from cw_server.data.difficulty import reach_action
from cw_server.data.pairs import Pair
from cw_server.sim.controller import TRANSLATION_PER_UNIT
from cw_server.sim.state import SimState

Policy = Callable[[int, dict, SimState | None], np.ndarray]  # (step, observation, live state) -> action
Factory = Callable[[Pair, SimState, dict, np.random.Generator], Policy]
CENTROID_GAIN = 2.0  # per metre of centroid difference, in units of the action's 1 cm
CENTROID_RADIUS_M = 0.01  # a point within this of the other cloud is shared by both
_NEIGHBOURS = np.array(list(itertools.product((-1, 0, 1), repeat=3)))  # a grid cell's 27 neighbours, itself included


@dataclass(frozen=True)
class Baseline:
    make: Factory
    modalities: tuple[str, ...] = ()  # what `obs` and `goal_obs` must hold
    reads_state: bool = False  # the policy is handed the live SimState (privileged, server-side only)


def _hold_action(pair: Pair, initial: SimState) -> np.ndarray:
    action = np.zeros(pair.actions.shape[1])
    if action.shape[0] == 7:
        action[6] = float(initial.gripper_command[0])
    return action


def zero(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    action = np.zeros(pair.actions.shape[1])
    return lambda t, obs, state: action


def hold(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    action = _hold_action(pair, initial)
    return lambda t, obs, state: action


def random(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    dim = pair.actions.shape[1]
    return lambda t, obs, state: np.asarray(rng.uniform(-1.0, 1.0, size=dim))


def _unmatched(points: np.ndarray, goal: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(goal points with no point within `radius`, points with no goal point within it), as
    the dense distance matrix would say, without building it: 40 ms a step on two clouds of
    1024 points, the servo's whole cost beside rendering.

    Only pairs in neighbouring cells of a grid a little coarser than `radius` are measured
    (a pair within `radius` differs by less than a cell on every axis, so lies in
    neighbouring cells), each with the dense matrix's own expression (`norm` of goal minus
    point over the last axis), so every comparison with `radius`, and hence the masks, is
    bit for bit the dense one's. Both clouds must be finite, as rendered clouds are."""
    cell = radius * 1.001
    low = np.minimum(points.min(axis=0), goal.min(axis=0))
    goal_cells = np.floor((goal - low) / cell).astype(np.int64) + 1  # + 1: a neighbour cell is never negative
    point_cells = np.floor((points - low) / cell).astype(np.int64) + 1
    shape = np.maximum(goal_cells.max(axis=0), point_cells.max(axis=0)) + 2
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    keys = point_cells @ strides
    order = np.argsort(keys, kind="stable")
    queries = ((goal_cells @ strides)[:, None] + _NEIGHBOURS @ strides).ravel()
    first = np.searchsorted(keys[order], queries, "left")
    counts = np.searchsorted(keys[order], queries, "right") - first
    starts = np.repeat(first - (np.cumsum(counts) - counts), counts)
    goal_index = np.repeat(np.arange(queries.size) // len(_NEIGHBOURS), counts)
    point_index = order[starts + np.arange(starts.size)]
    close = np.linalg.norm(goal[goal_index] - points[point_index], axis=1) <= radius
    missing, surplus = np.ones(len(goal), bool), np.ones(len(points), bool)
    missing[goal_index[close]] = False
    surplus[point_index[close]] = False
    return missing, surplus


def centroid_difference(points: np.ndarray, goal: np.ndarray, radius: float = CENTROID_RADIUS_M) -> np.ndarray:
    """Goal centroid minus current centroid, each over the points the other cloud lacks (no
    point of the other cloud within `radius`): what has to appear minus what has to go.
    Points both clouds share (the socket, the table edge) would only dilute the
    difference, and the box's crop makes the whole-cloud centroid rise as the hand comes
    down into view; zero when the clouds agree everywhere."""
    missing, surplus = _unmatched(points, goal, radius)
    if not missing.any() or not surplus.any():
        return np.zeros(3)
    return goal[missing].mean(axis=0) - points[surplus].mean(axis=0)


def centroid(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    base = _hold_action(pair, initial)
    goal = np.asarray(goal_obs[POINTCLOUD][:, :3], dtype=float)

    def policy(t: int, obs: dict, state: SimState | None) -> np.ndarray:
        delta = centroid_difference(np.asarray(obs[POINTCLOUD][:, :3], dtype=float), goal)
        action = base.copy()
        action[:3] = np.clip(CENTROID_GAIN * delta / TRANSLATION_PER_UNIT, -1.0, 1.0)
        return action

    return policy


def replay(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    """The held-out actions; past their end (a pair is solved by then) the last one again."""
    return lambda t, obs, state: pair.actions[min(t, len(pair.actions) - 1)]


def reach(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    """`reach_action` from the live state (handed in each step) to the pair's goal state."""
    goal, dim = SimState.from_vector(pair.goal_state, like=initial), pair.actions.shape[1]

    def policy(t: int, obs: dict, state: SimState | None) -> np.ndarray:
        if state is None:
            raise ValueError("reach reads the live simulator state: play it with reads_state")
        return reach_action(state, goal, dim)

    return policy


BASELINES: dict[str, Baseline] = {
    "zero": Baseline(zero), "hold": Baseline(hold), "random": Baseline(random),
    "centroid": Baseline(centroid, modalities=(POINTCLOUD,)), "reach": Baseline(reach, reads_state=True),
    "replay": Baseline(replay),
}
