"""A task holds no world state: environments that share one task object do not interact.

Each world's bodies and mechanism state (a fit's engagement, a thread's motor target, the
light) live in the scene that `Task.build_scene` creates for it. The truth to compare
with is an environment that has its task to itself: two environments stepped in turn on
one task object must each produce exactly the states of such a solo run.
"""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from cw_server import ContactWorldEnv
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.experts.base import NoisyExpert
from cw_server.data.experts.registry import make_expert
from cw_server.tasks.registry import TASKS, make_task

STEPS = 12
SEEDS = (0, 1)


def _states(envs: list[ContactWorldEnv], seeds: tuple[int, ...], steps: int) -> list[list[np.ndarray]]:
    """Reset each env with its seed and drive it with its noisy expert, the envs taking
    turns at every reset and step; the state vectors of each."""
    experts = [NoisyExpert(make_expert(env.task), scale=0.1) for env in envs]
    for env, expert, seed in zip(envs, experts, seeds, strict=True):
        env.reset(seed=seed)
        expert.reset(env.world, np.random.default_rng(seed))
    states: list[list[np.ndarray]] = [[env.get_state().to_vector()] for env in envs]
    for _ in range(steps):
        for env, expert, record in zip(envs, experts, states, strict=True):
            env.step(np.asarray(expert.act(env.world), dtype=np.float32))
            record.append(env.get_state().to_vector())
    return states


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_two_environments_sharing_one_task_run_as_if_alone(task_id):
    task = make_task(task_id)
    fields = copy.deepcopy(vars(task))
    identities = {name: id(value) for name, value in vars(task).items()}
    envs = [ContactWorldEnv(task) for _ in SEEDS]
    solo = []
    try:
        shared = _states(envs, SEEDS, STEPS)
        for seed in SEEDS:
            solo += _states([ContactWorldEnv(dataclasses.replace(task))], (seed,), STEPS)
        assert envs[0].scene is not envs[1].scene
    finally:
        for env in envs:
            env.close()
    for together, alone in zip(shared, solo, strict=True):
        np.testing.assert_array_equal(np.array(together), np.array(alone))
    assert vars(task) == fields and {name: id(value) for name, value in vars(task).items()} == identities


def test_a_task_cannot_be_changed_after_construction():
    task = make_task("disassembly_barbed_spike")
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.mechanics = None  # type: ignore[misc]


def test_releasing_one_fit_leaves_the_other_environments_fit_engaged():
    """The issue's case: two disassembly environments on one task; one expert pulls its part
    out while the other environment, stepped in between, keeps its part seated."""
    task = make_task("disassembly_barbed_spike")
    pulled, seated = ContactWorldEnv(task), ContactWorldEnv(task)
    try:
        seated.reset(seed=1)
        expert = make_expert(task)
        pulled.reset(seed=0)
        expert.reset(pulled.world, np.random.default_rng(0))
        for _ in range(task.spec.max_episode_steps):
            pulled.step(expert.act(pulled.world))
            seated.step(np.r_[np.zeros(6), -1.0])  # hand still, gripper open
            if not pulled.scene.engaged:
                break
        assert not pulled.scene.engaged and pulled.scene.lift() > task.mechanics.engagement_length
        assert seated.scene.engaged and abs(seated.scene.lift()) < 2e-4
        # The seated fit is intact: its own expert then pulls it out, and the released one stays released.
        episode = run_expert_episode(seated, 1, 0.0, task.spec.max_episode_steps)
        assert episode.completed and not pulled.scene.engaged
    finally:
        pulled.close()
        seated.close()
