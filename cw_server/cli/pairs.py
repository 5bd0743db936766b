"""`cw-server pairs build`: rebuild the held-out initial-goal pairs from their seeds.

Candidate episodes of all requested tasks run in a pool of `--workers` processes; the
pairs do not depend on the worker count. Without `--write` it only compares the rebuilt
pairs with the shipped files (a reproducibility check); with `--write` it replaces them
and updates the manifest, which changes the benchmark version whenever any pair changed.

`--write --out DIR` writes the dev split to DIR instead of the shipped folder: a new
benchmark version is built there task by task (`--tasks`; each run adds its tasks to DIR's
manifest, so a stopped rebuild goes on with the tasks still missing; within a task every
finished candidate episode is journalled in DIR/.journal, so running the same command
again after a stop resumes the task where it stood: `pair_journal`), checked with
`cw-server serve --benchmark DIR`, and shipped by copying DIR over `assets/benchmark`.

`--split test --seed-file FILE --out DIR` builds a private test split instead: the same
draw from the secret in FILE (`pair_builder.PairDraw`), written to DIR (pair files and a
manifest naming the split, without its seeds) for `cw-server serve --benchmark DIR`. Keep
FILE and DIR on the server: whoever has either can recover the held-out states.

Every pair is labelled `contact` by the reach oracle and each offset gets a contact slice
(`pair_builder`); the build prints, per task, the labels and the slice's size, and why an
offset's slice fell short of its target.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from cw_client.shared.arguments import add_tasks
from cw_client.shared.vocabulary import SPLITS, Split
from cw_server.data.pair_builder import CONTACT_TRIES, DEV_DRAW, PairBuildError, PairDraw, TaskDraw, build_pairs
from cw_server.data.pair_journal import CandidateJournal
from cw_server.data.pairs import (
    BENCHMARK_DIR,
    PAIRS_PER_OFFSET,
    BenchmarkIntegrityError,
    load_pairs,
    write_benchmark,
)
from cw_server.tasks.registry import TASKS, make_task

JOURNAL_FOLDER = ".journal"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["build"], help="build: regenerate the pairs from their seeds")
    add_tasks(parser, "comma-separated task ids, or 'all' (--task is the same option)", default="all")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="processes running candidate episodes (default: one per CPU)")
    parser.add_argument("--write", action="store_true", help="replace the shipped pair files and manifest")
    parser.add_argument("--split", choices=SPLITS, default=Split.DEV.value,
                        help="dev: the shipped public pairs; test: a private split drawn from --seed-file into --out")
    parser.add_argument("--seed-file", type=Path, help="the test split's secret (at least 16 bytes)")
    parser.add_argument("--out", type=Path,
                        help="where the test split is written; with --write, where the dev split is written "
                             "instead of the shipped folder")
    parser.add_argument("--pairs-per-offset", type=int, default=PAIRS_PER_OFFSET,
                        help=f"pairs per goal offset (default {PAIRS_PER_OFFSET}; fewer only for a test split)")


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


def _draw(args: argparse.Namespace) -> PairDraw:
    """The split's draw, after checking that the options fit it."""
    if args.split == Split.DEV:
        if args.seed_file is not None or args.pairs_per_offset != PAIRS_PER_OFFSET:
            raise ValueError("--seed-file and --pairs-per-offset build a test split: add --split test")
        if args.out is not None and not args.write:
            raise ValueError("--out writes the dev split elsewhere: add --write")
        return DEV_DRAW
    if args.seed_file is None or args.out is None or args.write:
        raise ValueError("--split test needs --seed-file FILE and --out DIR (and never --write: the shipped "
                         "files are the public dev split)")
    if args.pairs_per_offset < 1:
        raise ValueError(f"--pairs-per-offset must be >= 1; got {args.pairs_per_offset}")
    return PairDraw.from_secret(args.seed_file.read_bytes())


def _contact_lines(draw: TaskDraw) -> list[str]:
    entry = draw.manifest_entry()
    labels = "/".join(str(v) for v in entry["contact_pairs_per_offset"].values())
    found = "/".join(str(v) for v in entry["contact_slice"]["pairs_per_offset"].values())
    return [f"{draw.task_id}: contact pairs {labels} of the paper pairs, contact slice {found} per offset",
            *draw.contact_shortfall()]


def _journals(args: argparse.Namespace, task_ids: list[str], source: PairDraw) -> dict[str, CandidateJournal]:
    """A build that writes journals its candidates beside its output (`OUT/.journal`), so
    running the same command again after a stop resumes it; a comparison writes nothing."""
    if not (args.write or not source.public):
        return {}
    folder = (args.out or BENCHMARK_DIR) / JOURNAL_FOLDER
    return {t: CandidateJournal(folder, t, source, CONTACT_TRIES) for t in task_ids}


def _discard(journals: dict[str, CandidateJournal]) -> None:
    for journal in journals.values():
        journal.discard()


def run(args: argparse.Namespace) -> int:
    task_ids = sorted(TASKS) if args.tasks == "all" else [t.strip() for t in args.tasks.split(",")]
    unknown = [t for t in task_ids if t not in TASKS]
    if unknown:
        print(f"unknown tasks: {unknown}", file=sys.stderr)
        return 2
    try:
        source = _draw(args)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    journals = _journals(args, task_ids, source)
    try:
        draws = build_pairs(task_ids, {t: make_task(t).spec.action_dim for t in task_ids}, args.workers,
                            pairs_per_offset=args.pairs_per_offset, progress=_printer(), source=source,
                            stores=journals)
    except PairBuildError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    for draw in draws.values():
        print("\n".join(_contact_lines(draw)), flush=True)
    if not source.public:
        manifest = write_benchmark({t: (d.pairs(), d.manifest_entry()) for t, d in draws.items()}, args.out,
                                   split=Split.TEST, pair_draw_seed=None)
        print(f"wrote the {Split.TEST} split of {len(draws)} tasks to {args.out} in "
              f"{time.perf_counter() - start:.0f} s; benchmark version {manifest['benchmark_version']}")
        _discard(journals)
        return 0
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
        manifest = write_benchmark(built, args.out or BENCHMARK_DIR)
        print(f"wrote {len(built)} task files to {args.out or BENCHMARK_DIR}; "
              f"benchmark version {manifest['benchmark_version']} ({len(manifest['tasks'])} tasks)")
        _discard(journals)
        return 0
    return 1 if mismatched else 0
