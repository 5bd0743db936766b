"""`cw status JOB`: state, progress and log tail of one checkpoint job."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import server_command
from cw_client.client import Client
from cw_client.replies import JobStatusReply, Progress
from cw_client.shared.progress import format_eta


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", help="job id, as `cw submit` printed it")


def progress_text(progress: Progress) -> str:
    """'3/12 episodes, ETA 1m05s' (no ETA once done); the total is '?' while the server has
    not planned the job yet."""
    total = progress.get("total")
    text = f"{progress['done']}/{'?' if total is None else total} episodes"
    if total is not None and progress["done"] < total and "eta_s" in progress:
        text += f", {format_eta(progress['eta_s'])}"
    return text


def format_status(status: JobStatusReply) -> str:
    lines = [f"{'job':<10} {status['job']}", f"{'name':<10} {status['name']}", f"{'task':<10} {status['task']}",
             f"{'state':<10} {status['state']}",
             f"{'progress':<10} {progress_text(status['progress'])}"]
    lines += [f"{key:<10} {status[key]}" for key in ("submitted", "started", "finished", "message") if status.get(key)]
    if status.get("log_tail"):
        lines += ["log:", *(f"  {line}" for line in status["log_tail"])]
    return "\n".join(lines)


def _run(args: argparse.Namespace, client: Client) -> int:
    print(format_status(client.job_status(args.job)))
    return 0


COMMAND = server_command("show a checkpoint job's state and progress", _arguments, _run)
