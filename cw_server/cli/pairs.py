"""`cw-server pairs build`: rebuild the held-out initial-goal pairs from their seeds.

Without `--write` it only compares the rebuilt pairs with the shipped files (a
reproducibility check); with `--write` it replaces them and updates the manifest, which
changes the benchmark version whenever any pair changed.
"""
from __future__ import annotations

import argparse
import sys
import time

from cw_server.data.pairs import (BenchmarkIntegrityError, draw_pairs, heldout_episodes, load_pairs, manifest_entry,
                                  write_benchmark)
from cw_server.tasks.registry import TASKS, make_task


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["build"], help="build: regenerate the pairs from their seeds")
    parser.add_argument("--tasks", default="all", help="comma-separated task ids, or 'all'")
    parser.add_argument("--write", action="store_true", help="replace the shipped pair files and manifest")


def run(args: argparse.Namespace) -> int:
    task_ids = sorted(TASKS) if args.tasks == "all" else [t.strip() for t in args.tasks.split(",")]
    unknown = [t for t in task_ids if t not in TASKS]
    if unknown:
        print(f"unknown tasks: {unknown}", file=sys.stderr)
        return 2
    built, mismatched = {}, []
    for task_id in task_ids:
        start = time.perf_counter()
        episodes = heldout_episodes(task_id)
        pairs = draw_pairs(task_id, episodes, make_task(task_id).spec.action_dim)
        built[task_id] = (pairs, manifest_entry(pairs, episodes))
        status = "built"
        if not args.write:
            try:
                shipped = load_pairs(task_id).sha256
                status = "identical to the shipped file" if shipped == pairs.sha256 else "DIFFERS from the shipped file"
            except (FileNotFoundError, KeyError, BenchmarkIntegrityError) as error:
                status = f"cannot compare: {error}"
            if "identical" not in status:
                mismatched.append(task_id)
        print(f"{task_id}: {len(episodes)} held-out episodes, {len(pairs)} pairs, sha256 {pairs.sha256[:12]}, "
              f"{time.perf_counter() - start:.0f} s: {status}", flush=True)
    if args.write:
        manifest = write_benchmark(built)
        print(f"wrote {len(built)} task files; benchmark version {manifest['benchmark_version']}")
        return 0
    return 1 if mismatched else 0
