"""`cw`: the client-side command line.

So far it describes the observation modalities a ContactWorld environment can produce; the
server commands (tasks, submit, play, ...) arrive with the ZeroMQ service.
"""
from __future__ import annotations

import argparse
import json
import sys

from cw_client import __version__
from cw_client.modalities import MODALITY_SPECS


def _modalities(args: argparse.Namespace) -> int:
    rows = [{"key": s.key, "shape": list(s.shape), "dtype": s.dtype.str} for s in MODALITY_SPECS.values()]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for row in rows:
            print(f"{row['key']:<28} {str(tuple(row['shape'])):<16} {row['dtype']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cw", description="ContactWorld-PyBullet client")
    parser.add_argument("--version", action="version", version=f"cw {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    modalities = commands.add_parser("modalities", help="list observation keys with shape and dtype")
    modalities.add_argument("--json", action="store_true", help="print JSON instead of a table")
    modalities.set_defaults(run=_modalities)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
