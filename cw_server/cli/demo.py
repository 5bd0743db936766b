"""`cw-server demo`: the end-to-end main job on embedded defaults.

Starts a server on a free loopback port with a fresh state folder, submits the bundled
reference checkpoint through the thin client exactly as a user would (chunked upload,
sha256, job queue), shows progress, prints the metrics table, writes metrics_summary.json
and stops the server. The default slice is the first 5 pairs of each goal offset of
`insertion_usb` (20 episodes, about 30 s on 2 idle cores, where the reference scores the
README's 15 %); `--full` plays all 400.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from cw_client.client import Client
from cw_client.jobs import JobFailed, submit_checkpoint, wait
from cw_client.replies import JobStatusReply
from cw_client.settings import Settings
from cw_client.shared.arguments import add_checkpoint
from cw_client.shared.errors import ProtocolError
from cw_client.shared.jsonfile import write_json
from cw_client.shared.metrics import table
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK
from cw_server.service.launcher import ServerProcess

DEMO_PAIRS_PER_OFFSET = 5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--full", action="store_true", help="all held-out pairs instead of the demo slice")
    parser.add_argument("--pairs-per-offset", type=int, default=DEMO_PAIRS_PER_OFFSET,
                        help=f"the first N pairs of each offset (default {DEMO_PAIRS_PER_OFFSET}; ignored with --full)")
    add_checkpoint(parser, "checkpoint folder or archive (default: the bundled reference)",
                   default=REFERENCE_CHECKPOINT)
    parser.add_argument("--task", default=REFERENCE_TASK)
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="metrics_summary.json goes here")
    parser.add_argument("--state-dir", type=Path, default=None, help="server state (default: a temporary folder)")


def _progress(status: JobStatusReply) -> None:
    p = status["progress"]
    print(f"\r  job {status['job']}: {status['state']:<8} {p.get('done', 0)}/{p.get('total') or '?'} episodes",
          end="", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    pairs = None if args.full else args.pairs_per_offset
    with tempfile.TemporaryDirectory(prefix="cw-demo-") as scratch:
        state = args.state_dir or Path(scratch)
        print(f"starting a server (state in {state}) ...", file=sys.stderr)
        # settings=Settings(): the demo's own server has no CURVE, whatever CW_KEY says
        with ServerProcess(state) as server, Client(server.address, settings=Settings()) as client:
            hello = client.hello()
            print(f"server {hello['server_version']} at {server.address}, protocol {hello['protocol']}, "
                  f"benchmark {hello['benchmark']}", file=sys.stderr)
            slice_text = "all pairs" if pairs is None else f"first {pairs} pairs per offset"
            print(f"submitting {args.checkpoint.name} for {args.task} ({slice_text}) ...", file=sys.stderr)
            try:
                job = submit_checkpoint(client, args.checkpoint, args.task, pairs_per_offset=pairs)
                summary = wait(client, job, on_progress=_progress)
            except (ProtocolError, JobFailed) as error:
                print(f"\ncw-server demo: {type(error).__name__}: {error}", file=sys.stderr)
                return 2
            print(file=sys.stderr)
    out = args.out / "metrics_summary.json"
    write_json(out, summary)
    rate = summary["overall"]["success_rate"]["mean"]
    print(f"{args.task}, checkpoint {summary['submission']['checkpoint_sha256'][:12]}, "
          f"benchmark {summary['benchmark']['version']}: success {rate:.1%}")
    print(table(summary))
    print(f"full summary with provenance: {out}")
    return 0
