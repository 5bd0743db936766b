"""`cw results`: the leaderboards of the server's results store, one per comparable slice
(split, benchmark version, task, offsets and pairs; cw_client.shared.leaderboard): full-split
boards first, partial slices listed apart. `--json` and `--csv` export the same boards.

Without `--split` it shows the split the server scores on, as its `hello` announces it: a
server scoring a private test split lists test-split results, not an empty dev board."""
from __future__ import annotations

import argparse
import json

from cw_client.cli_commands.common import server_command
from cw_client.client import Client
from cw_client.shared import leaderboard


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--split", default=None,
                        help="the benchmark split to show (default: the one the server scores on; 'all': every one)")
    parser.add_argument("--task", default=None, help="only this task")
    export = parser.add_mutually_exclusive_group()
    export.add_argument("--json", action="store_true", help="print the boards as JSON")
    export.add_argument("--csv", action="store_true", help="print one CSV line per entry")


def _run(args: argparse.Namespace, client: Client) -> int:
    rows = client.results()["results"]
    chosen = args.split or client.hello()["split"]
    split = None if chosen == "all" else chosen
    boards = leaderboard.boards([dict(row) for row in rows], split=split, task=args.task)
    if args.json:
        print(json.dumps({"boards": boards}, indent=2))
    elif args.csv:
        print(leaderboard.to_csv(boards), end="")
    else:
        print(leaderboard.table(boards))
    return 0


COMMAND = server_command("show the leaderboards (ranked per comparable slice; --json, --csv)", _arguments, _run)
