"""`cw`: the client-side command line.

`cw modalities` describes the observation keys and `cw settings` the connection settings,
offline; the other commands talk to a ContactWorld server (cw_client/cli_commands/, one
module each). The connection options (--server, --key, --server-key, --timeout) may come
before or after the command.
"""
from __future__ import annotations

import argparse
import json
import sys

from cw_client import __version__
from cw_client.cli_commands import cancel, fetch, play, publish, results, settings, status, submit, tasks
from cw_client.cli_commands.common import connection_arguments
from cw_client.shared.dispatch import Command, build_parser, run
from cw_client.shared.modalities import MODALITY_SPECS


def _modalities_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _modalities(args: argparse.Namespace) -> int:
    rows = [{"key": s.key, "shape": list(s.shape), "dtype": s.dtype.str} for s in MODALITY_SPECS.values()]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for row in rows:
            print(f"{row['key']:<28} {str(tuple(row['shape'])):<16} {row['dtype']}")
    return 0


COMMANDS = {
    "modalities": Command("list observation keys with shape and dtype", _modalities_arguments, _modalities),
    "tasks": tasks.COMMAND,
    "submit": submit.COMMAND,
    "status": status.COMMAND,
    "fetch": fetch.COMMAND,
    "cancel": cancel.COMMAND,
    "publish": publish.PUBLISH,
    "unpublish": publish.UNPUBLISH,
    "results": results.COMMAND,
    "play": play.COMMAND,
    "settings": settings.COMMAND,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser("cw", "ContactWorld-PyBullet client", __version__, COMMANDS)
    connection_arguments(parser, defaults=True)
    return run(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
