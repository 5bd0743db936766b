"""Subcommand dispatch shared by the `cw` and `cw-server` command lines.

Each command is one entry in a table (name -> help, argument setup, handler), so adding a
command never grows an if-chain, and both programs parse the command line exactly once.
"""
from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    aliases: tuple[str, ...] = ()  # former names that still work


def build_parser(prog: str, description: str, version: str, commands: dict[str, Command]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"{prog} {version}")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name, command in commands.items():
        sub = subparsers.add_parser(name, help=command.help, aliases=list(command.aliases))
        command.add_arguments(sub)
        sub.set_defaults(run=command.run)
    return parser


def run(parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    args = parser.parse_args(argv)
    return args.run(args)
