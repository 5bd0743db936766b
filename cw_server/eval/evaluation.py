"""Score a world-model checkpoint on held-out pairs by planning with it: the benchmark's job.

The checkpoint is loaded in the safe format (no submitted code runs), environments are
made with exactly the modalities the model consumes, and the selected pairs are played
closed-loop with the CEM planner, once per planner seed. The result is the standard
metrics summary (cw_client.metrics) plus provenance, so a checkpoint job and an
action-stream run are scored by the same code.

Crash safety: with an output folder, every finished chunk of episodes is appended to
`episodes.jsonl` (flushed and fsynced) and a re-run with the same spec skips them, so a
killed evaluation loses at most the chunk in flight. Chunks are the lockstep batches of
`envs` consecutive pairs, so a resumed run plans exactly the batches an uninterrupted one
does and ends with identical records.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cw_client.jsonfile import write_json
from cw_client.metrics import summarise_episodes
from cw_server.env import make_env
from cw_server.eval.records import wire_record
from cw_server.eval.runner import run_pairs_parallel
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.summary import (
    EPISODES_FILE,
    SUMMARY_FILE,
    append_rows,
    benchmark_block,
    provenance,
    read_episodes,
)
from cw_server.model.checkpoint import load_checkpoint
from cw_server.planning.cem import CEMConfig, CEMPlanner
from cw_server.provenance import now

SPEC_FILE = "spec.json"


@dataclass
class Progress:
    done: int
    total: int
    last: dict | None = field(default=None)


def _prepare_folder(out_dir: Path, spec: EvaluationSpec, sha256: str) -> dict[int, list[dict]]:
    """Completed units of an earlier run of the same spec and checkpoint (or none)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    spec_path = out_dir / SPEC_FILE
    identity = {"spec": spec.to_dict(), "checkpoint_sha256": sha256}
    if spec_path.exists():
        if json.loads(spec_path.read_text()) != json.loads(json.dumps(identity)):
            raise ValueError(f"{out_dir} holds an evaluation of another spec or checkpoint; use a new folder")
    else:
        write_json(spec_path, identity)
    units: dict[int, list[dict]] = {}
    for row in read_episodes(out_dir / EPISODES_FILE):
        units.setdefault(int(row["unit"]), []).append(row["record"])
    return units


def evaluate_checkpoint(checkpoint: str | os.PathLike, spec: EvaluationSpec, out_dir: Path | None = None, *,
                        on_progress: Callable[[Progress], None] | None = None,
                        should_stop: Callable[[], bool] | None = None) -> dict | None:
    """The metrics summary of `checkpoint` on `spec`; written to out_dir/metrics_summary.json
    when given. Returns None when `should_stop()` turned true between chunks (cancelled)."""
    loaded = load_checkpoint(checkpoint)
    if loaded.task is not None and loaded.task != spec.task:
        raise ValueError(f"the checkpoint was trained for task {loaded.task!r}, not {spec.task!r}")
    started = now()
    clock = time.perf_counter()
    chunks = spec.chunks()
    total = sum(len(pairs) for _, pairs in chunks)
    units = _prepare_folder(out_dir, spec, loaded.sha256) if out_dir is not None else {}
    finished = {u: rows for u, rows in units.items() if len(rows) == len(chunks[u][1])}
    done = sum(len(rows) for rows in finished.values())
    wire = spec.wire_indices()
    selected = spec.pairs()
    envs = [make_env(spec.task, modalities=loaded.model.config.modalities) for _ in range(min(spec.envs, total))]
    try:
        for unit, (seed, pairs) in enumerate(chunks):
            if unit in finished:
                continue
            if should_stop is not None and should_stop():
                return None
            planner = CEMPlanner(loaded.model, CEMConfig(seed=seed, rollout_precision=spec.rollout_precision))
            played = run_pairs_parallel(envs, planner, pairs, threads=spec.threads)
            records = [wire_record(r, seed=seed, pair=wire[p.index]) for r, p in zip(played, pairs, strict=True)]
            finished[unit] = records
            if out_dir is not None:
                append_rows(out_dir / EPISODES_FILE, [{"unit": unit, "record": r} for r in records])
            done += len(records)
            if on_progress is not None:
                on_progress(Progress(done=done, total=total, last=records[-1]))
    finally:
        for env in envs:
            env.close()
    records = [r for unit in range(len(chunks)) for r in finished[unit]]
    summary = summarise_episodes(
        records,
        submission={"kind": "checkpoint", "name": spec.name or loaded.sha256[:12], "checkpoint_sha256": loaded.sha256},
        benchmark=benchmark_block(spec.task, spec.offsets, spec.pairs_per_offset,
                                  {o: [wire[p.index] for p in selected if p.offset == o] for o in spec.offsets},
                                  spec.directory))
    summary["planner"] = {**CEMConfig(rollout_precision=spec.rollout_precision).to_dict(), "seeds": list(spec.seeds),
                          "envs": spec.envs, "threads": spec.threads}
    summary["provenance"] = provenance(started, time.perf_counter() - clock, checkpoint_sha256=loaded.sha256,
                                       threads=spec.threads, directory=spec.directory)
    if out_dir is not None:
        write_json(out_dir / SUMMARY_FILE, summary)
    return summary
