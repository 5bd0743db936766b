"""What a scripted expert is, and the teleoperation-like noise every demonstration gets.

Experts are built from the task (its immutable geometry and mechanics) and read privileged
simulator state (poses of parts, joint angles) from the world's scene, `world.scene`, at
every step (a restore rebuilds the world and with it the scene); they return clean
actions. `NoisyExpert` adds smooth, bounded noise so that demonstrations vary the way a
SpaceMouse operator's do, without changing their intent.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from cw_server.sim.world import World


class Expert(Protocol):
    def reset(self, world: World, rng: np.random.Generator) -> None:
        """Called once after the task initialised the world."""

    def act(self, world: World) -> np.ndarray:
        """The next action in [-1, 1] (6-D or 7-D as the task's action_dim)."""


class NoisyExpert:
    """Ornstein-Uhlenbeck noise on the pose part of the action; the gripper stays clean.

    `scale` is the stationary standard deviation in action units (0.1 = 1 mm / 5 mrad per
    step) during full-speed motion; `correlation` in [0, 1) how much of the previous noise
    is kept each step. Like an operator who steadies the hand for fine work, the noise
    shrinks with the expert's own command: to 30 % of `scale` when the expert holds still.
    """

    def __init__(self, expert: Expert, scale: float = 0.1, correlation: float = 0.8) -> None:
        self.expert = expert
        self.scale = scale
        self.correlation = correlation
        self._noise = np.zeros(6)
        self._rng = np.random.default_rng(0)

    def reset(self, world: World, rng: np.random.Generator) -> None:
        self._rng = rng
        self._noise = np.zeros(6)
        self.expert.reset(world, rng)

    def act(self, world: World) -> np.ndarray:
        action = np.array(self.expert.act(world), dtype=float)
        innovation = self.scale * np.sqrt(1.0 - self.correlation**2)
        self._noise = self.correlation * self._noise + innovation * self._rng.standard_normal(6)
        effort = min(1.0, float(np.abs(action[:6]).max()))
        action[:6] += self._noise * (0.3 + 0.7 * effort)
        return np.clip(action, -1.0, 1.0)
