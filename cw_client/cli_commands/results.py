"""`cw results`: the finished checkpoint jobs, oldest first, then the leaderboard (names
ranked by success averaged over tasks, cw_client.metrics.leaderboard)."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import no_arguments, server_command
from cw_client.client import Client
from cw_client.metrics import leaderboard, leaderboard_table


def _run(args: argparse.Namespace, client: Client) -> int:
    results = client.results()["results"]
    if not results:
        print("no finished jobs")
        return 0
    print(f"{'job':<18} {'name':<20} {'task':<28} {'sha256':<12} {'success':>8} {'hard':>7}  finished")
    for row in results:
        hard = row.get("hard_success_rate")  # absent in records of servers before benchmark v2
        hard_text = "-" if hard is None else f"{100 * hard:.1f}%"
        print(f"{row['job']:<18} {row['name'][:20]:<20} {row['task']:<28} {row['checkpoint_sha256'][:12]:<12} "
              f"{100 * row['success_rate']:>7.1f}% {hard_text:>7}  {row['finished']}")
    print()
    print(leaderboard_table(leaderboard(results)))
    return 0


COMMAND = server_command("list finished checkpoint jobs and the leaderboard", no_arguments, _run)
