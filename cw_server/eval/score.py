"""Score a world-model checkpoint on a task's held-out pairs by planning with it.

The checkpoint is loaded in the safe format (no submitted code runs), an environment is
made with exactly the modalities the model consumes, and each selected pair is played
closed-loop with the CEM planner until success or its budget. The summary reports the
paper's numbers per goal offset and their average, plus what the score was measured on.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from cw_server.data.pairs import OFFSETS, Pair, load_pairs, read_manifest
from cw_server.env import make_env
from cw_server.model.checkpoint import load_checkpoint
from cw_server.planning.cem import CEMConfig, CEMPlanner
from cw_server.planning.runner import EpisodeRecord, run_pairs_parallel


@dataclass(frozen=True)
class ScoreConfig:
    task: str
    pairs_per_offset: int | None = None  # None: all pairs (the full benchmark)
    envs: int = 4  # environments planned in one batch
    threads: int = 2
    cem: CEMConfig = CEMConfig()


def select_pairs(task: str, pairs_per_offset: int | None) -> list[Pair]:
    """The first `pairs_per_offset` pairs of each offset, in file order (a documented slice)."""
    pairs = load_pairs(task)
    return [p for offset in OFFSETS for p in pairs.with_offset(offset)[:pairs_per_offset]]


def summarise(records: list[EpisodeRecord]) -> dict:
    """Per-offset success rate, end errors, steps to success and planning cost; and their mean."""
    by_offset = {}
    for offset in OFFSETS:
        chosen = [r for r in records if r.offset == offset]
        if not chosen:
            continue
        solved = [r for r in chosen if r.success]
        end = {k: float(np.mean([r.final_errors[k] for r in chosen])) for k in chosen[0].final_errors}
        by_offset[str(offset)] = {
            "pairs": len(chosen), "success_rate": len(solved) / len(chosen),
            "steps_to_success": float(np.mean([r.steps for r in solved])) if solved else None,
            "final_errors": end,
            "planning_cost": float(np.mean([r.costs[-1] for r in chosen if r.costs])),
            "plan_ms_median": float(np.median(np.concatenate([r.plan_ms for r in chosen]))),
        }
    rates = [v["success_rate"] for v in by_offset.values()]
    return {"offsets": by_offset, "success_rate": float(np.mean(rates)) if rates else None}


def score_checkpoint(checkpoint: Path, config: ScoreConfig,
                     on_record: Callable[[EpisodeRecord], None] | None = None) -> dict:
    loaded = load_checkpoint(checkpoint)
    model = loaded.model
    pairs = select_pairs(config.task, config.pairs_per_offset)
    envs = [make_env(config.task, modalities=model.config.modalities) for _ in range(config.envs)]
    start = time.time()
    try:
        records = run_pairs_parallel(envs, CEMPlanner(model, config.cem), pairs, threads=config.threads,
                                     on_record=on_record)
    finally:
        for env in envs:
            env.close()
    return {
        "task": config.task, "checkpoint_sha256": loaded.sha256, "benchmark_version": read_manifest()["benchmark_version"],
        "pairs_per_offset": config.pairs_per_offset, "pairs": [int(p.index) for p in pairs], "cem": config.cem.to_dict(),
        "seconds": time.time() - start, **summarise(records),
    }


def write_summary(summary: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".tmp")
    temporary.write_text(json.dumps(summary, indent=2) + "\n")
    temporary.replace(path)
