"""`ContactWorld/<task>-v0`: every registered task as a Gymnasium id (`cw_server.env.make_env`).

`import cw_server` registers them (cw_server/__init__.py calls `register_envs`), so after
it, or in one call (`module:id` imports the module first),

    env = gymnasium.make("cw_server:ContactWorld/insertion_usb-v0", modalities=("pointcloud", "wrist"))

is `make_env("insertion_usb", modalities=...)` behind Gymnasium's usual wrappers. Gymnasium
1.x has no plugin entry points any more, so an import is how a package's ids get
registered. Without `modalities` the environment observes what a server session does
(`cw_client.shared.modalities.DEFAULT_MODALITIES`); the task's own step limit truncates episodes,
so no TimeLimit is added.
"""
from __future__ import annotations

import gymnasium

from cw_client.shared.modalities import DEFAULT_MODALITIES
from cw_server.tasks.registry import TASKS

NAMESPACE = "ContactWorld"


def env_id(task_id: str) -> str:
    """The Gymnasium id of a task simulated in this process."""
    return f"{NAMESPACE}/{task_id}-v0"


def register_envs() -> None:
    """Register `ContactWorld/<task>-v0` for every task of the registry (`import cw_server` does, once)."""
    for task_id in TASKS:
        gymnasium.register(env_id(task_id), entry_point="cw_server.env:make_env",
                           kwargs={"task_id": task_id, "modalities": DEFAULT_MODALITIES})

