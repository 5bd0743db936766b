"""`cw fetch JOB`: a finished job's metrics summary and episode records (`job_result`).

Without options it prints the metrics table; `--json` prints the summary itself
(docs/protocol.md section 6, its `episodes` included), `--out DIR` writes
DIR/metrics_summary.json (the server's file as it is) and DIR/records.jsonl (one episode
record per line, e.g. for `pandas.read_json(path, lines=True)`)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from cw_client.cli_commands.common import server_command
from cw_client.client import Client
from cw_client.shared.atomic import atomic_write
from cw_client.shared.jsonfile import write_json
from cw_client.shared.metrics import table
from cw_client.shared.vocabulary import Split

SUMMARY_FILE = "metrics_summary.json"
RECORDS_FILE = "records.jsonl"


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", help="job id, as `cw submit`, `cw play --scored` or `cw results --json` names it")
    output = parser.add_mutually_exclusive_group()
    output.add_argument("--out", type=Path, help=f"write {SUMMARY_FILE} and {RECORDS_FILE} into this folder")
    output.add_argument("--json", action="store_true", help="print the summary JSON (episode records included)")


def write_result(folder: Path, summary: dict) -> tuple[Path, Path]:
    """Write SUMMARY and its episode records into FOLDER, each file atomically."""
    summary_path, records_path = folder / SUMMARY_FILE, folder / RECORDS_FILE
    write_json(summary_path, summary)
    atomic_write(records_path, "".join(json.dumps(record) + "\n" for record in summary["episodes"]).encode())
    return summary_path, records_path


def _run(args: argparse.Namespace, client: Client) -> int:
    summary = client.job_result(args.job)["summary"]
    if args.json:
        print(json.dumps(summary, indent=2))
    elif args.out is not None:
        summary_path, records_path = write_result(args.out, summary)
        print(f"wrote {summary_path} and {records_path} ({len(summary['episodes'])} episode records)")
    else:
        submission, benchmark = summary["submission"], summary["benchmark"]
        print(f"job {args.job}: {submission['name']} ({submission['kind']}), {benchmark['task']}, "
              f"{benchmark.get('split', Split.DEV)} split, {len(summary['episodes'])} episodes")
        print(table(summary))
    return 0


COMMAND = server_command("download a finished job's metrics summary and episode records", _arguments, _run)
