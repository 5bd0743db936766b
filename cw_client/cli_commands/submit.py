"""`cw submit CHECKPOINT --task T`: upload a checkpoint and queue its evaluation; with --wait,
follow it to the end and print the metrics table."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import positive_float, positive_int, server_command
from cw_client.cli_commands.status import progress_text
from cw_client.client import Client
from cw_client.jobs import submit_checkpoint, wait
from cw_client.replies import JobStatusReply
from cw_client.shared.arguments import add_checkpoint, int_list
from cw_client.shared.metrics import table


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint(parser, "checkpoint folder (config.json + model.safetensors) or .tar archive")
    parser.add_argument("--task", required=True)
    parser.add_argument("--pairs-per-offset", type=positive_int, help="first N pairs of each offset (default all)")
    parser.add_argument("--offsets", type=int_list, help="comma-separated, e.g. 12,24 (default all)")
    parser.add_argument("--seeds", type=int_list, help="planner seeds, comma-separated (default 0)")
    parser.add_argument("--name", help="submission name (default: the first 12 hex digits of the sha256)")
    parser.add_argument("--rollout-precision", choices=("float32", "bfloat16", "int8"))
    parser.add_argument("--wait", action="store_true", help="follow the job and print its metrics")
    parser.add_argument("--poll", type=positive_float, default=1.0, help="seconds between status polls with --wait")


def _progress(status: JobStatusReply) -> None:
    print(f"{status['job']}: {status['state']} {progress_text(status['progress'])}", flush=True)


def _run(args: argparse.Namespace, client: Client) -> int:
    job = submit_checkpoint(client, args.checkpoint, args.task, pairs_per_offset=args.pairs_per_offset,
                            offsets=args.offsets, seeds=args.seeds, name=args.name,
                            rollout_precision=args.rollout_precision)
    print(job, flush=True)
    if args.wait:
        summary = wait(client, job, poll_s=args.poll, on_progress=_progress)
        print(table(summary))
    return 0


COMMAND = server_command("upload a checkpoint and queue its evaluation", _arguments, _run)
