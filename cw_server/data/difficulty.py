"""How far from solved the held-out pairs start, read from the shipped pairs.

A pair's initial errors come straight from its stored states (the derived object and
end-effector poses of the initial state against the goal poses), so counting the hard
pairs of a benchmark (`cw_server.tasks.success`, `PoseErrors.hard`) needs no simulation;
an episode restored from the pair reports the same errors in its record.
"""
from __future__ import annotations

from functools import cache
from pathlib import Path

from cw_server.data.pairs import BENCHMARK_DIR, OFFSETS, Pair, TaskPairs, load_pairs
from cw_server.sim.state import SimState
from cw_server.tasks.success import PoseErrors, pose_errors


def initial_errors(pair: Pair) -> PoseErrors:
    object_pose, ee_pose = SimState.derived_poses(pair.initial_state)
    return pose_errors({"object_pose": object_pose, "ee_pose": ee_pose}, pair.goal)


def hard_pairs_per_offset(pairs: TaskPairs) -> dict[str, int]:
    """{offset: number of its pairs that start hard}, every benchmark offset."""
    counts = {str(offset): 0 for offset in OFFSETS}
    for pair in pairs:
        counts[str(pair.offset)] += int(initial_errors(pair).hard)
    return counts


@cache
def task_hard_pairs(task_id: str, directory: Path = BENCHMARK_DIR) -> dict[str, int] | None:
    """`hard_pairs_per_offset` of a task's pairs in `directory` (default: the shipped dev
    split); None where the benchmark has none. Read once per process (the pair files do not
    change under a running server)."""
    try:
        return hard_pairs_per_offset(load_pairs(task_id, directory))
    except (FileNotFoundError, KeyError):
        return None
