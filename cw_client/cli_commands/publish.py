"""`cw publish JOB` and `cw unpublish JOB`: list one of your jobs in everyone's `cw results`,
or stop listing it (until published, a job's entry is listed to its owner only)."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import server_command
from cw_client.client import Client
from cw_client.shared.dispatch import Command


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", help="job id, as `cw submit` or `cw play --scored` printed it")


def _command(publish: bool) -> Command:
    def run(args: argparse.Namespace, client: Client) -> int:
        reply = client.publish(args.job) if publish else client.unpublish(args.job)
        print(f"job {reply['job']}: {'published (listed for everyone)' if reply['published'] else 'not published'}")
        return 0

    help = "list a job in everyone's results" if publish else "stop listing a job in others' results"
    return server_command(help, _arguments, run)


PUBLISH = _command(True)
UNPUBLISH = _command(False)
