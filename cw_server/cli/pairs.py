"""`cw-server pairs build`: rebuild the held-out initial-goal pairs from their seeds.

Candidate episodes of all requested tasks run in a pool of `--workers` processes; the
pairs do not depend on the worker count. Without `--write` it only compares the rebuilt
pairs with the shipped files (a reproducibility check); with `--write` it replaces them
and updates the manifest, which changes the benchmark version whenever any pair changed.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from cw_server.data.pair_builder import PairBuildError, build_pairs
from cw_server.data.pairs import BenchmarkIntegrityError, load_pairs, write_benchmark
from cw_server.tasks.registry import TASKS, make_task


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["build"], help="build: regenerate the pairs from their seeds")
    parser.add_argument("--tasks", default="all", help="comma-separated task ids, or 'all'")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="processes running candidate episodes (default: one per CPU)")
    parser.add_argument("--write", action="store_true", help="replace the shipped pair files and manifest")


def _printer(every_s: float = 10.0):
    """Progress lines, at most one per `every_s` seconds per task."""
    last: dict[str, float] = {}

    def show(line: str) -> None:
        task_id, now = line.split(":", 1)[0], time.perf_counter()
        if now - last.get(task_id, 0.0) >= every_s:
            last[task_id] = now
            print(f"  {line}", flush=True)
    return show


def _compare(task_id: str, sha256: str) -> str:
    try:
        shipped = load_pairs(task_id).sha256
    except (FileNotFoundError, KeyError, BenchmarkIntegrityError) as error:
        return f"cannot compare: {error}"
    return "identical to the shipped file" if shipped == sha256 else "DIFFERS from the shipped file"


def run(args: argparse.Namespace) -> int:
    task_ids = sorted(TASKS) if args.tasks == "all" else [t.strip() for t in args.tasks.split(",")]
    unknown = [t for t in task_ids if t not in TASKS]
    if unknown:
        print(f"unknown tasks: {unknown}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        draws = build_pairs(task_ids, {t: make_task(t).spec.action_dim for t in task_ids}, args.workers,
                            progress=_printer())
    except PairBuildError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    built, mismatched = {}, []
    for task_id, draw in draws.items():
        pairs, entry = draw.pairs(), draw.manifest_entry()
        built[task_id] = (pairs, entry)
        status = "built" if args.write else _compare(task_id, pairs.sha256)
        if not args.write and "identical" not in status:
            mismatched.append(task_id)
        print(f"{task_id}: {len(pairs)} pairs from {entry['heldout_episodes']} held-out episodes "
              f"(seeds {entry['candidate_seeds'][0]}-{entry['candidate_seeds'][1]}), sha256 {pairs.sha256[:12]}: "
              f"{status}", flush=True)
    print(f"{len(task_ids)} tasks in {time.perf_counter() - start:.0f} s with {args.workers} workers", flush=True)
    if args.write:
        manifest = write_benchmark(built)
        print(f"wrote {len(built)} task files; benchmark version {manifest['benchmark_version']}")
        return 0
    return 1 if mismatched else 0
