"""`cw tasks`: the server's tasks with their action size and step limit."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import no_arguments, server_command
from cw_client.client import Client


def _run(args: argparse.Namespace, client: Client) -> int:
    tasks = client.list_tasks()["tasks"]
    print(f"{'task':<28} {'category':<12} {'action':>6} {'max steps':>9}  description")
    for task in tasks:
        print(f"{task['id']:<28} {task['category']:<12} {task['action_dim']:>6} {task['max_steps']:>9}  "
              f"{task['description']}")
    return 0


COMMAND = server_command("list the server's tasks", no_arguments, _run)
