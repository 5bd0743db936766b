"""What a task is: a spec, a scene and an initial-state distribution. Nothing else.

Tasks stay a few hooks on purpose (robosuite's lesson): the world, controller and sensors
are shared, and a task only says what to build and how to randomise it.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_server.sim.world import Scene, World


@dataclass(frozen=True)
class TaskSpec:
    task_id: str
    category: str  # insertion | disassembly | screwing | exploration
    action_dim: int  # 6 (grip fixed after initialisation) or 7 (with gripper command)
    max_episode_steps: int
    randomisation: str  # as in the paper's table "task_setup"
    paper_demos: int  # demonstrations in the paper's dataset


class Task(ABC):
    spec: TaskSpec

    @abstractmethod
    def build_scene(self, client: BulletClient) -> Scene:
        """Create the task's bodies (always in the same order) and describe them."""

    @abstractmethod
    def initialise(self, world: World, rng: np.random.Generator) -> None:
        """Randomise the freshly built world and bring it to the episode's first state."""

    @abstractmethod
    def completed(self, world: World) -> bool:
        """Whether the task's physical goal is reached (plug seated, part removed, ...).

        This ends a demonstration; benchmark scoring uses the goal-pose criterion in
        `cw_server.tasks.success` instead."""
