"""The benchmark-v2 physics audit in one command (issue 9): every finding's figures beside
its v1 values, each measured in this run by the finding's own benchmark, plus the held-out
pairs' independence (finding 6) from the shipped files against the v1 files in git history.

  2. insertion jamming          benchmarks/bench_insertion.py
  3. disassembly fits           benchmarks/bench_disassembly.py
  4. screwing grasp             benchmarks/bench_screwing.py
  5. tactile force field        benchmarks/bench_tactile.py
  6. held-out pairs             distinct episodes and overlapping windows per offset (here)
  7. framing                    benchmarks/bench_framing.py
  1. live runs and restores     benchmarks/bench_restore.py

    python benchmarks/bench_physics.py [--only 6,7] [--v1-commit c4e5532]
"""
from __future__ import annotations

import argparse
import io
import subprocess
import sys
from pathlib import Path

import numpy as np

from cw_server.data.pairs import OFFSETS, load_pairs
from cw_server.tasks.registry import TASKS

HERE = Path(__file__).resolve().parent
FINDINGS = {
    "1": ["bench_restore.py"],
    "2": ["bench_insertion.py"],
    "3": ["bench_disassembly.py"],
    "4": ["bench_screwing.py"],
    "5": ["bench_tactile.py"],
    "7": ["bench_framing.py"],
}
V1_COMMIT = "c4e5532"  # the last commit shipping benchmark v1 (cw-bench-1-42936a5a0bba)


def _independence(episode_seed: np.ndarray, start: np.ndarray, offset_of: np.ndarray) -> str:
    """Per offset: distinct source episodes, and the share of pairs whose window overlaps
    another pair's window of the same offset in the same episode."""
    cells = []
    for offset in OFFSETS:
        mine = offset_of == offset
        seeds, starts = episode_seed[mine], start[mine]
        overlapping = sum(
            np.any((seeds == s) & (np.abs(starts - t) < offset) & (np.arange(len(seeds)) != i))
            for i, (s, t) in enumerate(zip(seeds, starts, strict=True)))
        cells.append(f"{len(np.unique(seeds)):>4} / {overlapping / max(len(seeds), 1):>4.0%}")
    return "".join(f"{cell:>14}" for cell in cells)


def _v1_arrays(task_id: str, commit: str) -> dict[str, np.ndarray] | None:
    shown = subprocess.run(["git", "show", f"{commit}:assets/benchmark/{task_id}.npz"], cwd=HERE,
                           capture_output=True)
    if shown.returncode != 0:
        return None
    with np.load(io.BytesIO(shown.stdout)) as archive:
        return {key: archive[key] for key in ("episode_seed", "start", "offset")}


def pairs_table(commit: str) -> None:
    print("6. held-out pairs: distinct episodes / pairs overlapping another window, per offset")
    print(f"{'task':<28}{'set':<4}" + "".join(f"{f'offset {o}':>14}" for o in OFFSETS))
    for task_id in sorted(TASKS):
        v1 = _v1_arrays(task_id, commit)
        if v1 is not None:
            print(f"{task_id:<28}{'v1':<4}{_independence(v1['episode_seed'], v1['start'], v1['offset'])}")
        arrays = load_pairs(task_id).arrays
        print(f"{task_id:<28}{'v2':<4}{_independence(arrays['episode_seed'], arrays['start'], arrays['offset'])}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="1,2,3,4,5,6,7", help="comma-separated finding numbers")
    parser.add_argument("--v1-commit", default=V1_COMMIT)
    args = parser.parse_args()
    for finding in args.only.split(","):
        print(f"\n===== finding {finding} =====", flush=True)
        if finding == "6":
            pairs_table(args.v1_commit)
            continue
        for script in FINDINGS[finding]:
            subprocess.run([sys.executable, str(HERE / script)], check=True)


if __name__ == "__main__":
    main()
