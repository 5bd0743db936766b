"""The Gymnasium face of a task: `make_env(task_id, modalities=..., seed=...)`.

Reward is the paper's success indicator when a goal is given (`reset(options={"goal": ...})`),
otherwise 0: ContactWorld scores goal-reaching, not shaped returns. `reset` can also start
from an explicit `SimState` (`options={"state": ...}`), which is how held-out initial-goal
pairs are replayed.

After every step the simulator is checked for faults (`cw_server.sim.faults`: a body
faster than a physical bound, deep penetration, non-finite state). A faulted step ends the
episode as a failure: `info["sim_fault"]` says what happened, `success` is False whatever
the poses read, reward is 0 and `truncated` is True.
"""
from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from cw_client.shared.modalities import ACTION_SPEC, MODALITY_SPECS
from cw_server.sim.controller import validate_action
from cw_server.sim.faults import detect_fault
from cw_server.sim.observations import ObservationSuite
from cw_server.sim.physics import PhysicsConfig
from cw_server.sim.state import SimState
from cw_server.sim.world import DEFAULT_PHYSICS, World
from cw_server.tasks.base import Task, TaskScene
from cw_server.tasks.registry import make_task
from cw_server.tasks.success import pose_errors


def _observation_space(modalities: tuple[str, ...]) -> spaces.Dict:
    boxes: dict[str, spaces.Space] = {}
    for key in modalities:
        spec = MODALITY_SPECS[key]  # bounds from the spec: the same numbers task_spec sends
        low = -np.inf if spec.low is None else spec.low
        high = np.inf if spec.high is None else spec.high
        boxes[key] = spaces.Box(low, high, spec.shape, spec.dtype.type)
    return spaces.Dict(boxes)


class ContactWorldEnv(gymnasium.Env):
    """One task in its own PyBullet world, observed through the chosen modalities.

    Actions are the task's normalised end-effector deltas (ACTION_SPEC's bounds, the same
    ones the server sends); observations are a dict of the chosen modalities only, so an
    environment renders nothing it was not asked for.
    """

    metadata = {"render_modes": []}

    def __init__(self, task: Task, modalities: tuple[str, ...] = (), seed: int | None = None,
                 physics: PhysicsConfig = DEFAULT_PHYSICS) -> None:
        """Build the world (not yet reset).

        Args:
            task: the task (shared, immutable).
            modalities: observation keys (`cw_client.shared.modalities`); none: state only.
            seed: the first reset's seed, when that reset names none.
            physics: the solver recipe (the benchmark's by default).
        """
        self.task = task  # immutable: environments may share one task object
        self.suite = ObservationSuite(modalities, task.spec.view)
        self.world: World[TaskScene] = World(task.build_scene, physics, workspace=task.spec.workspace,
                                             force_limit=task.spec.arm_force_limit, arm_drive=task.spec.arm_drive)
        self.observation_space = _observation_space(self.suite.modalities)
        self.action_space = spaces.Box(ACTION_SPEC.low, ACTION_SPEC.high, (task.spec.action_dim,),
                                       ACTION_SPEC.dtype.type)
        self._first_seed = seed
        self._goal: Any = None
        self._t = 0

    @property
    def scene(self) -> TaskScene:
        """This environment's scene (bodies, mechanism state); a new one after every reset."""
        return self.world.scene

    @property
    def modalities(self) -> tuple[str, ...]:
        """The observation keys every observation holds, in the suite's order."""
        return self.suite.modalities

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: from `options["state"]` (a SimState, as held-out pairs are
        replayed) or from the task's seeded randomisation; `options["goal"]` (a SimState)
        makes reward and `info["success"]` the paper's success indicator.

        Returns:
            (observation, info): info holds `t`, the object and end-effector poses, and with
            a goal the pose errors and `success`.
        """
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
        super().reset(seed=seed)
        options = options or {}
        state = options.get("state")
        if state is not None:
            self.world.set_state(state)
        else:
            self.world.rebuild()
            self.world.scene.initialise(self.world, self.np_random)
        self._goal = options.get("goal")
        self._t = 0
        return self.suite.observe(self.world), self._info()

    def step(self, action: Any):
        """Apply one action for one control period (validated: shape, finite, clipped).

        Returns:
            (observation, reward, terminated, truncated, info): terminated when the goal is
            reached; truncated when the task's step budget is spent or the simulator
            faulted (`info["sim_fault"]`, which also makes the step a failure).
        """
        validated = validate_action(action, self.task.spec.action_dim)
        self.world.step(validated)
        self._t += 1
        info = self._info()
        fault = detect_fault(self.world)
        if fault is not None:
            info["sim_fault"] = fault
            if "success" in info:
                info["success"] = False
        succeeded = bool(info.get("success", False))
        truncated = self._t >= self.task.spec.max_episode_steps or fault is not None
        return self.suite.observe(self.world), float(succeeded), succeeded, truncated, info

    def get_state(self) -> SimState:
        """The full simulator state: restoring it with `set_state` continues bit for bit."""
        return self.world.get_state()

    def set_state(self, state: SimState) -> None:
        """Restore a state from `get_state` (or a pair file) without starting an episode."""
        self.world.set_state(state)

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"t": self._t, "object_pose": self.world.object_pose(), "ee_pose": self.world.ee_pose()}
        if self._goal is not None:
            errors = pose_errors(info, self._goal)
            info["errors"] = errors.as_dict()
            info["success"] = errors.success
        return info

    def close(self) -> None:
        """Disconnect the world's physics client."""
        self.world.close()


def make_env(task_id: str, modalities: tuple[str, ...] | list[str] = (), seed: int | None = None,
             physics: PhysicsConfig = DEFAULT_PHYSICS) -> ContactWorldEnv:
    """Build the Gymnasium environment of a registered task with the given observations."""
    return ContactWorldEnv(make_task(task_id), tuple(modalities), seed=seed, physics=physics)
