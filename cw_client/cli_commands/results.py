"""`cw results`: the finished checkpoint jobs, oldest first."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import no_arguments, server_command
from cw_client.client import Client


def _run(args: argparse.Namespace, client: Client) -> int:
    results = client.results()["results"]
    if not results:
        print("no finished jobs")
        return 0
    print(f"{'job':<24} {'name':<20} {'task':<24} {'sha256':<12} {'success':>8}  finished")
    for row in results:
        rate = "-" if row.get("success_rate") is None else f"{100 * row['success_rate']:.1f}%"
        print(f"{row['job']:<24} {row['name']:<20} {row['task']:<24} {str(row['checkpoint_sha256'])[:12]:<12} "
              f"{rate:>8}  {row['finished']}")
    return 0


COMMAND = server_command("list finished checkpoint jobs", no_arguments, _run)
