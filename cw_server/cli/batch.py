"""`cw-server batch SPEC.toml`: score many submissions into the results store, resumably.

The spec (docs/batch_spec.md) names checkpoints and built-in baselines, tasks,
offsets, pairs and seeds; every finished chunk of episodes goes into
`STATE_DIR/results.sqlite` at once, so a killed batch run again with the same spec
resumes where it stopped. Progress (one line per episode, with an ETA) goes to stderr,
the ranked boards of the batch's tasks to stdout at the end. `cw-server serve` on the same
state dir lists the entries in `results`.

`--benchmark DIR` scores on the pairs in DIR instead of the shipped dev split (or the
spec's own `benchmark` folder): a private test split from `cw-server pairs build --split
test`, whose entries are stored under its split and version.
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
    parser.add_argument("--benchmark", type=Path, default=None, metavar="DIR",
                        help="score on the pairs in DIR (a private test split, `cw-server pairs build --split "
                             "test`); default: the spec's `benchmark`, else the shipped dev split")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="where checkpoint chunks are played: here (local) or on a Ray cluster (ray, "
                             "pip install '.[cluster]'); baselines always play here")
    parser.add_argument("--ray-address", default=None, metavar="ADDRESS",
                        help="the Ray cluster's head (host:6379 or 'auto'); default RAY_ADDRESS, else a local Ray")


def run(args: argparse.Namespace) -> int:
    from cw_client.shared import leaderboard
    from cw_server.eval.backends import make_backend
    from cw_server.eval.backends.base import BackendUnavailable, ChunkFailed
    from cw_server.eval.batch import run_batch  # torch: only when scoring
    from cw_server.eval.batch_spec import BatchSpecError, load_batch_spec
    from cw_server.eval.store import ResultStore, StoreError
    from cw_server.model.checkpoint import CheckpointError

    if args.ray_address is not None and args.backend != "ray":
        print("cw-server batch: --ray-address needs --backend ray", file=sys.stderr)
        return 2
    backend = None
    try:
        spec = load_batch_spec(args.spec, benchmark=args.benchmark)
        backend = make_backend(args.backend, args.ray_address)
        with ResultStore.in_state_dir(args.state_dir) as store:
            boards = run_batch(spec, store, backend=backend)
    except (BatchSpecError, StoreError, CheckpointError, BackendUnavailable, ChunkFailed, sqlite3.Error, KeyError,
            ValueError, OSError) as error:
        print(f"cw-server batch: {error}", file=sys.stderr)
        return 2
    finally:
        if backend is not None:
            backend.close()
    print(leaderboard.table(boards))
    return 0
