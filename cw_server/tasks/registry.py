"""The one list of task ids: each category module's tasks, keyed by their spec's id.

A task is immutable (`cw_server.tasks.base`), so each id has one task object, shared by
every environment that runs it; each world gets its own scene from `Task.build_scene`.
The scripted experts belong to the data stage, which this stage cannot import: the
complete entries (task and expert per id) are `cw_server.data.experts.registry.ENTRIES`,
built from this table.
"""
from __future__ import annotations

from cw_server.tasks import disassembly, exploration, insertion, screwing
from cw_server.tasks.base import Task


def _by_id(*tasks: Task) -> dict[str, Task]:
    table = {task.spec.task_id: task for task in tasks}
    if len(table) != len(tasks):
        raise ValueError("two tasks share a task id")
    return table


TASKS: dict[str, Task] = _by_id(*insertion.TASKS, *disassembly.TASKS, *screwing.TASKS, *exploration.TASKS)


def make_task(task_id: str) -> Task:
    """The task registered as `task_id` (the same immutable object on every call)."""
    try:
        return TASKS[task_id]
    except KeyError:
        raise KeyError(f"unknown task {task_id!r}; known: {sorted(TASKS)}") from None
