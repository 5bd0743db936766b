"""The complete registry: one entry per task id, with its task (spec and scene factory) and
its scripted expert.

Layering puts the experts at the data stage and the tasks before it, so the tasks cannot
name their experts. The resolution: `cw_server.tasks.registry.TASKS` is the one list of
task ids, and every entry here is derived from it; each category's expert module says
which expert demonstrates which of its tasks (with that task's calibration). Building the
entries fails at import when a task has no expert or an expert names no registered task,
so the two cannot disagree.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cw_server.data.experts import disassembly, exploration, insertion, screwing
from cw_server.data.experts.base import Expert
from cw_server.tasks.base import Task
from cw_server.tasks.registry import TASKS


@dataclass(frozen=True)
class TaskEntry:
    task: Task  # the immutable spec; `task.build_scene` makes each world's scene
    expert: Callable[[Task], Expert]  # the scripted expert's factory, given the task


def _entries() -> dict[str, TaskEntry]:
    experts: dict[str, Callable] = {**insertion.EXPERTS, **disassembly.EXPERTS, **screwing.EXPERTS,
                                    **exploration.EXPERTS}
    missing, unknown = sorted(set(TASKS) - set(experts)), sorted(set(experts) - set(TASKS))
    if missing or unknown:
        raise ImportError(f"tasks without an expert: {missing}; experts for unknown tasks: {unknown}")
    return {task_id: TaskEntry(task, experts[task_id]) for task_id, task in TASKS.items()}


ENTRIES: dict[str, TaskEntry] = _entries()


def make_expert(task: Task) -> Expert:
    """A fresh expert for `task` (experts keep per-episode state; tasks keep none)."""
    try:
        return ENTRIES[task.spec.task_id].expert(task)
    except KeyError:
        raise KeyError(f"no expert for task {task.spec.task_id!r}") from None
