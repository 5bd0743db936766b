"""The argument conventions of both command lines (`cw` and `cw-server`), decided once here.

- A checkpoint is the positional CHECKPOINT of every command that reads one (`cw submit`,
  `cw-server evaluate`, `validate`, `prediction-error`, `export-onnx`, `demo`); the older
  `--checkpoint C` still works and means the same (giving both is an error).
- A command that takes one task reads `--task T`; one that takes several reads `--tasks
  a,b` and accepts `--task` as the same option.
- Lists of integers (offsets, seeds, layer widths) are comma-separated and read by
  `int_list`, the one parser of them.
"""
from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def int_list(text: str) -> list[int]:
    """'12,24' -> [12, 24] (an argparse type; empty parts are skipped)."""
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


class _GivenPositional(argparse.Action):
    """Store an optional positional only when it was given: argparse hands an absent one
    its default, which would overwrite the value `--checkpoint C` stored in the same place."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: str | Sequence[Any] | None, option_string: str | None = None) -> None:
        if values is not self.default:
            setattr(namespace, self.dest, values)


def add_checkpoint(parser: argparse.ArgumentParser, help: str, *, default: Path | None = None) -> None:
    """`args.checkpoint` (a Path) from the positional CHECKPOINT or the former `--checkpoint`;
    required unless DEFAULT is given."""
    either = parser.add_mutually_exclusive_group(required=default is None)
    either.add_argument("checkpoint", nargs="?", type=Path, default=default, action=_GivenPositional,
                        metavar="CHECKPOINT", help=help)
    either.add_argument("--checkpoint", dest="checkpoint", type=Path, default=argparse.SUPPRESS,
                        help=argparse.SUPPRESS)  # the former spelling


def add_tasks(parser: argparse.ArgumentParser, help: str, *, default: str) -> None:
    """`args.tasks` (the text: comma-separated task ids) from `--tasks` or `--task`."""
    parser.add_argument("--tasks", "--task", dest="tasks", default=default, metavar="TASKS", help=help)
