"""Task id -> scripted expert, merged from one table per task category."""
from __future__ import annotations

from cw_server.data.experts import disassembly, exploration, insertion, screwing
from cw_server.data.experts.base import Expert
from cw_server.tasks.base import Task

EXPERTS = {**insertion.EXPERTS, **disassembly.EXPERTS, **screwing.EXPERTS, **exploration.EXPERTS}


def make_expert(task: Task) -> Expert:
    try:
        return EXPERTS[task.spec.task_id](task)
    except KeyError:
        raise KeyError(f"no expert for task {task.spec.task_id!r}") from None
