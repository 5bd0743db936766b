"""Baseline policies that every score is read against: a planner that does not beat them
has learnt nothing about the task, and one that nears `replay` has little left to learn.

A baseline is `make(pair, initial, goal_obs, rng) -> policy(t, obs) -> action` plus the
observations it needs (`modalities`); the server plays it like any action stream
(`cw_server.eval.players.BaselinePlayer`), from the same pair restore, with the same
episode record and metrics.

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
* `replay`: the pair's held-out actions, replayed from its start: the upper bound (replay
  reaches every goal by construction). The actions never leave the server; this exists
  only as a named baseline scored server-side.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cw_client.modalities import POINTCLOUD
from cw_server.data.pairs import Pair
from cw_server.sim.controller import TRANSLATION_PER_UNIT
from cw_server.sim.state import SimState

Policy = Callable[[int, dict], np.ndarray]  # (step, observation) -> action
Factory = Callable[[Pair, SimState, dict, np.random.Generator], Policy]
CENTROID_GAIN = 2.0  # per metre of centroid difference, in units of the action's 1 cm
CENTROID_RADIUS_M = 0.01  # a point within this of the other cloud is shared by both


@dataclass(frozen=True)
class Baseline:
    make: Factory
    modalities: tuple[str, ...] = ()  # what `obs` and `goal_obs` must hold


def _hold_action(pair: Pair, initial: SimState) -> np.ndarray:
    action = np.zeros(pair.actions.shape[1])
    if action.shape[0] == 7:
        action[6] = float(initial.gripper_command[0])
    return action


def zero(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    action = np.zeros(pair.actions.shape[1])
    return lambda t, obs: action


def hold(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    action = _hold_action(pair, initial)
    return lambda t, obs: action


def random(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    dim = pair.actions.shape[1]
    return lambda t, obs: np.asarray(rng.uniform(-1.0, 1.0, size=dim))


def centroid_difference(points: np.ndarray, goal: np.ndarray, radius: float = CENTROID_RADIUS_M) -> np.ndarray:
    """Goal centroid minus current centroid, each over the points the other cloud lacks (no
    point of the other cloud within `radius`): what has to appear minus what has to go.
    Points both clouds share (the socket, the table edge) would only dilute the
    difference, and the box's crop makes the whole-cloud centroid rise as the hand comes
    down into view; zero when the clouds agree everywhere."""
    distance = np.linalg.norm(goal[:, None, :] - points[None, :, :], axis=2)
    missing, surplus = distance.min(axis=1) > radius, distance.min(axis=0) > radius
    if not missing.any() or not surplus.any():
        return np.zeros(3)
    return goal[missing].mean(axis=0) - points[surplus].mean(axis=0)


def centroid(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    base = _hold_action(pair, initial)
    goal = np.asarray(goal_obs[POINTCLOUD][:, :3], dtype=float)

    def policy(t: int, obs: dict) -> np.ndarray:
        delta = centroid_difference(np.asarray(obs[POINTCLOUD][:, :3], dtype=float), goal)
        action = base.copy()
        action[:3] = np.clip(CENTROID_GAIN * delta / TRANSLATION_PER_UNIT, -1.0, 1.0)
        return action

    return policy


def replay(pair: Pair, initial: SimState, goal_obs: dict, rng: np.random.Generator) -> Policy:
    """The held-out actions; past their end (a pair is solved by then) the last one again."""
    return lambda t, obs: pair.actions[min(t, len(pair.actions) - 1)]


BASELINES: dict[str, Baseline] = {
    "zero": Baseline(zero), "hold": Baseline(hold), "random": Baseline(random),
    "centroid": Baseline(centroid, modalities=(POINTCLOUD,)), "replay": Baseline(replay),
}
