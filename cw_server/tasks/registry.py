"""The one place where task ids map to task objects."""
from __future__ import annotations

from typing import Callable

from cw_server.tasks.base import Task, TaskSpec
from cw_server.tasks.insertion import InsertionGeometry, InsertionTask

INSERTION_RANDOMISATION = "plug rotation +-10 deg + socket position +-0.05 m"


def _insertion_usb() -> Task:
    spec = TaskSpec("insertion_usb", "insertion", action_dim=6, max_episode_steps=120,
                    randomisation=INSERTION_RANDOMISATION, paper_demos=201)
    # USB-A: 12.0 x 4.5 mm tongue in a 12.6 x 5.1 mm receptacle (0.3 mm per side).
    geometry = InsertionGeometry(tip_size=(0.012, 0.0045, 0.012), body_size=(0.016, 0.008, 0.02),
                                 clearance=0.0006, socket_depth=0.012)
    return InsertionTask(spec, geometry)


TASKS: dict[str, Callable[[], Task]] = {
    "insertion_usb": _insertion_usb,
}


def make_task(task_id: str) -> Task:
    try:
        return TASKS[task_id]()
    except KeyError:
        raise KeyError(f"unknown task {task_id!r}; known: {sorted(TASKS)}") from None
