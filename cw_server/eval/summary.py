"""What every scored run's summary holds beside its metrics, whoever chose its actions: the
`benchmark` block, the provenance, and the summary of a planned job (`summarise`).

Checkpoint jobs and batches (driver.py) and server-recorded action-stream runs (stream.py)
build their summaries with these, so a stored run of either kind is read, listed and
ranked alike. The metrics themselves are `cw_client.shared.metrics.summarise_episodes`, the
one metrics function. Torch-free: session workers write scored runs.
"""
from __future__ import annotations

from pathlib import Path

from cw_client.shared.metrics import summarise_episodes
from cw_server.data.pairs import BENCHMARK_DIR, MANIFEST_PATH, PAPER_SLICE, read_manifest, split_of
from cw_server.eval.spec import EvaluationSpec
from cw_server.provenance import now, software_versions


def benchmark_block(task: str, offsets, pairs_per_offset: int | None, pairs: dict[int, list[int]],
                    directory: Path = BENCHMARK_DIR, pair_slice: str = PAPER_SLICE) -> dict:
    """The `benchmark` part of a summary: what exactly was played (which slice of pairs),
    on which split and benchmark version."""
    manifest = read_manifest(directory / MANIFEST_PATH.name)
    return {"version": manifest["benchmark_version"], "split": split_of(manifest), "task": task,
            "offsets": [int(o) for o in offsets], "pairs_per_offset": pairs_per_offset, "pair_slice": pair_slice,
            "pairs": {str(o): [int(i) for i in v] for o, v in pairs.items()}}


def provenance(started: str, seconds: float, *, threads: int, checkpoint_sha256: str | None = None,
               directory: Path = BENCHMARK_DIR) -> dict:
    """Where a summary came from: benchmark and code versions, packages, times."""
    manifest = read_manifest(directory / MANIFEST_PATH.name)
    return {"benchmark_version": manifest["benchmark_version"], "split": split_of(manifest),
            "checkpoint_sha256": checkpoint_sha256, **software_versions("numpy", "pybullet", "torch"),
            "started": started, "finished": now(), "seconds": float(seconds), "threads": int(threads)}


def summarise(records: list[dict], spec: EvaluationSpec, *, submission: dict, planner: dict, started: str,
              seconds: float, checkpoint_sha256: str | None = None) -> dict:
    """The metrics summary of `records` played on `spec` (cw_client.shared.metrics, the code every
    kind of submission is scored with) with what was played, on which split, how, and provenance."""
    selected = spec.pairs()
    summary = summarise_episodes(
        records, submission=submission,
        benchmark=benchmark_block(spec.task, spec.offsets, spec.pairs_per_offset,
                                  {o: [p.pair for p in selected if p.offset == o] for o in spec.offsets},
                                  spec.directory, spec.pair_slice))
    summary["planner"] = planner
    summary["provenance"] = provenance(started, seconds, checkpoint_sha256=checkpoint_sha256, threads=spec.threads,
                                       directory=spec.directory)
    return summary
