"""One entry per task id, each with its spec, a scene factory and an expert that acts."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import ContactWorldEnv
from cw_server.data.experts import registry
from cw_server.tasks.base import TaskScene
from cw_server.tasks.registry import TASKS


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_every_task_id_has_a_spec_a_scene_and_an_expert(task_id):
    entry = registry.ENTRIES[task_id]
    assert entry.task is TASKS[task_id] and entry.task.spec.task_id == task_id
    env = ContactWorldEnv(entry.task, seed=0)
    try:
        env.reset()
        assert isinstance(env.scene, TaskScene)
        assert env.world.object_pose().shape == (7,)
        expert = entry.expert(entry.task)
        expert.reset(env.world, np.random.default_rng(0))
        for _ in range(3):
            action = np.asarray(expert.act(env.world))
            assert action.shape == (entry.task.spec.action_dim,) and np.all(np.abs(action) <= 1.0)
            env.step(action)
    finally:
        env.close()


def test_the_entries_cover_exactly_the_registered_tasks():
    assert list(registry.ENTRIES) == list(TASKS)


def test_a_task_without_an_expert_fails_when_the_entries_are_built(monkeypatch):
    extra = TASKS["insertion_usb"]
    monkeypatch.setattr(registry, "TASKS", {**TASKS, "insertion_unknown": extra})
    with pytest.raises(ImportError, match="insertion_unknown"):
        registry._entries()
