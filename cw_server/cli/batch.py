"""`cw-server batch SPEC.toml`: score many submissions into the results store, resumably.

The spec (cw_server/eval/batch_spec.py) names checkpoints and built-in baselines, tasks,
offsets, pairs and seeds; every finished chunk of episodes goes into
`STATE_DIR/results.sqlite` at once, so a killed batch run again with the same spec
resumes where it stopped. Progress (one line per episode, with an ETA) goes to stderr,
the ranked boards of the batch's tasks to stdout at the end. `cw-server serve` on the same
state dir lists the entries in `results`.
"""
from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

from cw_server.service.config import ServerConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, help="the batch spec (TOML)")
    parser.add_argument("--state-dir", type=Path, default=ServerConfig().state_dir,
                        help="where results.sqlite lives (default: the server's, ./cw_state)")


def run(args: argparse.Namespace) -> int:
    from cw_client import leaderboard
    from cw_server.eval.batch import run_batch  # torch: only when scoring
    from cw_server.eval.batch_spec import BatchSpecError, load_batch_spec
    from cw_server.eval.store import ResultStore, StoreError
    from cw_server.model.checkpoint import CheckpointError

    try:
        spec = load_batch_spec(args.spec)
        with ResultStore.in_state_dir(args.state_dir) as store:
            boards = run_batch(spec, store)
    except (BatchSpecError, StoreError, CheckpointError, sqlite3.Error, KeyError, ValueError, OSError) as error:
        print(f"cw-server batch: {error}", file=sys.stderr)
        return 2
    print(leaderboard.table(boards))
    return 0
