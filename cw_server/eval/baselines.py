"""Baseline policies that every score is read against: they need no model and see no
observation, so a planner that does not beat them has learnt nothing about the task.

A policy here is `make(pair, action_dim, rng) -> policy(t) -> action`, the form
`cw_server.eval.play.play_pair` plays.

* `zero`: all zeros. In the 7-D tasks the gripper entry 0 is a command, not "no change":
  it sets each finger to 20 mm (half open), so zero actions let go of a grasped part.
* `hold`: zero motion and the gripper command the pair started with: the arm stays where
  it is and a grasp stays a grasp, the fairest "do nothing".
* `random`: uniform in [-1, 1] per entry, seeded.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cw_server.data.pairs import Pair
from cw_server.sim.state import SimState

Policy = Callable[[int], np.ndarray]
BaselineFactory = Callable[[Pair, SimState, np.random.Generator], Policy]


def zero(pair: Pair, initial: SimState, rng: np.random.Generator) -> Policy:
    action = np.zeros(pair.actions.shape[1])
    return lambda t: action


def hold(pair: Pair, initial: SimState, rng: np.random.Generator) -> Policy:
    action = np.zeros(pair.actions.shape[1])
    if action.shape[0] == 7:
        action[6] = float(initial.gripper_command[0])
    return lambda t: action


def random(pair: Pair, initial: SimState, rng: np.random.Generator) -> Policy:
    dim = pair.actions.shape[1]
    return lambda t: rng.uniform(-1.0, 1.0, dim)


BASELINES: dict[str, BaselineFactory] = {"zero": zero, "hold": hold, "random": random}
