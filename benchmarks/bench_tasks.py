"""Task and benchmark-pair figures (issue 3), per task, all measured in this run:

  * expert: completion rate of the noisy expert over training-split seeds, episode length,
    and collection speed (control steps/s with no observations);
  * replay: fraction of held-out pairs that replaying the held-out actions from the
    restored initial state solves (the benchmark's determinism; target >= 90 %);
  * baselines (`cw_server.eval.baselines`, played by the server's own `BaselinePlayer`):
    fraction solved within the budget by zero actions, holding still with the pair's
    gripper command, uniform random actions, the privileged `reach` oracle and the
    point-cloud `centroid` servo, on the first pairs of each offset; where the pair file
    carries contact labels (benchmark v4 on), also on the labelled contact pairs among
    them and on the first pairs of each offset's contact slice; no pair may be solved at
    step 0.

    python benchmarks/bench_tasks.py [--tasks all] [--seeds 20] [--baseline-pairs 25] [--workers 2]
                                     [--benchmark DIR] [--record FILE.jsonl]

A sweep over every task takes hours on two cores, so with `--record` each task's figures
are appended to a JSON-lines file as soon as that task is done (one fsynced line, keyed
by the task's pair-file hash and the run's settings), and a rerun with the same file
reuses them: a stopped sweep goes on with the tasks still missing, and a table can be
printed again from the record alone.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from cw_client.shared.atomic import append_to
from cw_server import make_env, success
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import (
    BENCHMARK_DIR,
    CONTACT_SLICE,
    EXPERT_NOISE,
    MANIFEST_PATH,
    OFFSETS,
    PAPER_SLICE,
    load_pairs,
    read_manifest,
)
from cw_server.data.partitions import Partition, episode_seed
from cw_server.eval.play import play_pair, replay_actions
from cw_server.eval.players import BaselinePlayer
from cw_server.sim.state import SimState
from cw_server.tasks.registry import TASKS

BASELINE_NAMES = ("zero", "hold", "random", "reach", "centroid")  # replay is measured above, on every pair


def _expert(task_id: str, seeds: int) -> dict:
    env = make_env(task_id)
    completed, lengths, steps, start = 0, [], 0, time.perf_counter()
    try:
        for index in range(seeds):
            episode = run_expert_episode(env, episode_seed(Partition.TRAIN, index), EXPERT_NOISE,
                                         env.task.spec.max_episode_steps)
            steps += episode.steps
            if episode.completed:
                completed += 1
                lengths.append(episode.steps)
    finally:
        env.close()
    return {"expert_rate": completed / seeds, "length_mean": float(np.mean(lengths)) if lengths else 0.0,
            "length_min": min(lengths, default=0), "length_max": max(lengths, default=0),
            "steps_per_s": steps / (time.perf_counter() - start)}


def read_lines(path: Path) -> list[dict]:
    """The record's lines; a partial last line (killed mid-write) is dropped."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return rows


def cut_torn_tail(path: Path) -> None:
    """Drop a last line without its newline (a kill mid-write), so the next append starts a
    line of its own instead of gluing a good line onto the torn one."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)
            os.fsync(f.fileno())


def append_line(path: Path, row: dict) -> None:
    """Append one line, fsynced, whole or not at all."""
    append_to(path, (json.dumps(row) + "\n").encode(), fsync=True)


def _rate(records: list[dict]) -> float | None:
    return sum(r["success"] for r in records) / len(records) if records else None


def _pairs(task_id: str, baseline_pairs: int, directory: Path) -> dict:
    pairs = load_pairs(task_id, directory)
    env = make_env(task_id)
    replayed, at_start = 0, 0
    try:
        like = env.get_state()
        for pair in pairs:
            at_start += success(SimState.from_vector(pair.initial_state, like=like), pair.goal)
            replayed += play_pair(env, pair, replay_actions(pair), steps=pair.offset).success
    finally:
        env.close()
    paper = [p for offset in OFFSETS for p in pairs.with_offset(offset, PAPER_SLICE)[:baseline_pairs]]
    contact_slice = [p for offset in OFFSETS for p in pairs.with_offset(offset, CONTACT_SLICE)[:baseline_pairs]]
    figures: dict = {"pairs": len(pairs), "replay_rate": replayed / len(pairs), "baseline_pairs": len(paper),
                     "contact_labelled": sum(bool(p.contact) for p in paper) if pairs.labelled else None,
                     "contact_slice_pairs": len(contact_slice), "solved_at_start": at_start}
    for name in BASELINE_NAMES:
        player = BaselinePlayer(name, task_id)
        try:
            on_paper = player.play(0, paper)
            on_slice = player.play(0, contact_slice)
        finally:
            player.close()
        figures[f"{name}_rate"] = _rate(on_paper)
        figures[f"{name}_contact_rate"] = _rate([r for r, p in zip(on_paper, paper, strict=True) if p.contact])
        figures[f"{name}_slice_rate"] = _rate(on_slice)
    return figures


def _measure(job: tuple[str, int, int, Path]) -> tuple[str, dict]:
    task_id, seeds, baseline_pairs, directory = job
    return task_id, {**_expert(task_id, seeds), **_pairs(task_id, baseline_pairs, directory)}


def _record_key(task_id: str, seeds: int, baseline_pairs: int, directory: Path) -> dict:
    """What a recorded task's figures depend on: its pair file (by content hash) and the settings."""
    pairs_sha = read_manifest(directory / MANIFEST_PATH.name)["tasks"][task_id]["sha256"]
    return {"task": task_id, "pairs_sha256": pairs_sha, "seeds": seeds, "baseline_pairs": baseline_pairs}


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{value:.0%}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--seeds", type=int, default=20, help="training-split seeds per task for the expert figures")
    parser.add_argument("--baseline-pairs", type=int, default=25, help="pairs per offset for zero/random actions")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--benchmark", type=Path, default=BENCHMARK_DIR,
                        help="pair files and manifest to measure (default: the shipped ones)")
    parser.add_argument("--record", type=Path, default=None,
                        help="JSON-lines file: each finished task is appended, and tasks already in it are reused")
    args = parser.parse_args()
    task_ids = sorted(TASKS) if args.tasks == "all" else args.tasks.split(",")
    keys = {task_id: _record_key(task_id, args.seeds, args.baseline_pairs, args.benchmark) for task_id in task_ids}
    if args.record is not None:
        cut_torn_tail(args.record)  # a line cut short by a kill: its task is rerun, the next line starts clean
    recorded = read_lines(args.record) if args.record is not None else []
    results = {line["key"]["task"]: line["figures"] for line in recorded
               if line.get("key") == keys.get(line.get("key", {}).get("task"))}
    if results:
        print(f"reusing {len(results)} recorded tasks from {args.record}: {', '.join(sorted(results))}")
    missing = [task_id for task_id in task_ids if task_id not in results]
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(_measure, (task_id, args.seeds, args.baseline_pairs, args.benchmark))
                   for task_id in missing]
        for future in as_completed(futures):  # recorded as each finishes, not in submission order
            task_id, figures = future.result()
            results[task_id] = figures
            if args.record is not None:
                append_line(args.record, {"key": keys[task_id], "figures": figures})
    print(f"{'task':<28}{'expert':>8}{'len mean':>9}{'min-max':>9}{'steps/s':>9}{'replay':>8}"
          + "".join(f"{name:>9}" for name in BASELINE_NAMES) + f"{'at t=0':>7}")
    for task_id in task_ids:
        r = results[task_id]
        print(f"{task_id:<28}{r['expert_rate']:>8.0%}{r['length_mean']:>9.0f}{r['length_min']:>5}-{r['length_max']:<3}"
              f"{r['steps_per_s']:>9.0f}{r['replay_rate']:>8.1%}"
              + "".join(f"{_percent(r[name + '_rate']):>9}" for name in BASELINE_NAMES) + f"{r['solved_at_start']:>7}")
    print("\non contact pairs: the labelled ones among those pairs (count) | the contact slice (count)")
    for task_id in task_ids:
        r = results[task_id]
        labelled = "-" if r["contact_labelled"] is None else str(r["contact_labelled"])
        print(f"{task_id:<28}" + "".join(f"{name} {_percent(r[name + '_contact_rate'])}"
                                         f"|{_percent(r[name + '_slice_rate'])}  " for name in BASELINE_NAMES)
              + f"({labelled} | {r['contact_slice_pairs']})")
    print(f"(expert over {args.seeds} training seeds per task with noise {EXPERT_NOISE}; replay over all pairs; "
          f"baselines over {args.baseline_pairs} pairs per offset and slice, seed 0; steps/s on one core per worker, "
          f"{args.workers} workers; pairs from {args.benchmark})")

if __name__ == "__main__":
    main()
