"""The one place where task ids map to task objects: one factory table per category."""
from __future__ import annotations

from typing import Callable

from cw_server.tasks import disassembly, exploration, insertion, screwing
from cw_server.tasks.base import Task

TASKS: dict[str, Callable[[], Task]] = {
    **insertion.FACTORIES, **disassembly.FACTORIES, **screwing.FACTORIES, **exploration.FACTORIES,
}


def make_task(task_id: str) -> Task:
    try:
        return TASKS[task_id]()
    except KeyError:
        raise KeyError(f"unknown task {task_id!r}; known: {sorted(TASKS)}") from None
