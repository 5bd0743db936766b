"""`cw-server`: the server-side command line. One subcommand per module, dispatched by table."""
from __future__ import annotations

import argparse
import sys
from typing import Callable

from cw_server.cli import render

# name -> (help, add_arguments, run)
COMMANDS: dict[str, tuple[str, Callable, Callable]] = {
    "render": ("write a PNG per observation and a contact sheet", render.add_arguments, render.run),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cw-server", description="ContactWorld-PyBullet server tools")
    commands = parser.add_subparsers(dest="command", required=True)
    for name, (help_text, add_arguments, run) in COMMANDS.items():
        sub = commands.add_parser(name, help=help_text)
        add_arguments(sub)
        sub.set_defaults(run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
