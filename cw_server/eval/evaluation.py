"""Score a world-model checkpoint on held-out pairs by planning with it: the benchmark's job.

The checkpoint is loaded in the safe format (no submitted code runs; the reference format or
an ONNX checkpoint of any architecture, cw_server.model.kinds), environments are
made with exactly the modalities the model consumes, and the selected pairs are played
closed-loop with the CEM planner, once per planner seed. The result is the standard
metrics summary (cw_client.shared.metrics) plus provenance, so a checkpoint job and an
action-stream run are scored by the same code.

Where the episodes are played is the backend's business (cw_server.eval.backends: in
this process by default, or on a Ray cluster); chunks come back as they finish, in any
order, and the summary lists the records in the spec's order whatever the backend.

Crash safety: with an output folder, every finished chunk of episodes is appended to
`episodes.jsonl` (flushed and fsynced) and a re-run with the same spec skips them, so a
killed evaluation loses at most the chunks in flight. Chunks are the lockstep batches of
`envs` consecutive pairs, so a resumed run plans exactly the batches an uninterrupted one
does and ends with identical records. Rows are kept one per episode key (offset, pair,
seed), so a chunk stored twice counts once, and a line torn by a kill is cut off before
the file is appended to again. Progress is reported per episode (in-process, and as Ray's
actors report them), with an ETA; a chunk's last episode is reported after the chunk is
saved, so a progress count that reaches a chunk's end never promises an episode a kill
could lose, however many chunks are in flight.

The summary's `submission` names the checkpoint by its archive sha256 and by its content
hash (cw_server.model.identity) with its modalities, latent size and parameter count;
`benchmark` names the split and the benchmark version.
"""
from __future__ import annotations

import json
import os
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from cw_client.shared.vocabulary import SubmissionKind
from cw_server.eval.backends.base import Backend, EpisodeKey, Work, episode_key
from cw_server.eval.backends.local import LocalBackend
from cw_server.eval.job_folder import JobFolder
from cw_server.eval.progress import EtaClock, Progress
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.summary import summarise
from cw_server.model.identity import summarise as summarise_model
from cw_server.model.kinds import load_world_model
from cw_server.model.onnx.format import FORMAT as ONNX_FORMAT
from cw_server.planning.cem import CEMConfig
from cw_server.provenance import now, package_version


def _prepare_folder(folder: JobFolder, spec: EvaluationSpec, sha256: str, job: str) -> dict[EpisodeKey, dict]:
    """Episodes an earlier run of the same spec and checkpoint stored (or none), by key."""
    folder.path.mkdir(parents=True, exist_ok=True)
    identity = {"spec": spec.to_dict(), "checkpoint_sha256": sha256}
    stored = folder.read_spec()
    if stored is None:
        folder.write_spec(identity)
    elif stored != json.loads(json.dumps(identity)):
        raise ValueError(f"{folder.path} holds an evaluation of another spec or checkpoint; use a new folder")
    return {episode_key(job, row["record"]): row["record"] for row in folder.resume_episodes()}


def evaluate_checkpoint(checkpoint: str | os.PathLike, spec: EvaluationSpec, out_dir: Path | None = None, *,
                        backend: Backend | None = None, job: str | None = None,
                        on_progress: Callable[[Progress], None] | None = None,
                        should_stop: Callable[[], bool] | None = None) -> dict | None:
    """The metrics summary of `checkpoint` on `spec`, its chunks played by `backend` (default:
    in this process); written to out_dir/metrics_summary.json when given; `on_progress`
    hears of every finished episode. `job` names the work in episode keys (default: the
    checkpoint's digest). Returns None when `should_stop()` turned true between chunks
    (cancelled); raises ChunkFailed when a
    chunk could not be played within the backend's retries."""
    loaded = load_world_model(checkpoint, threads=spec.threads)  # validated once, wherever episodes play
    if loaded.task is not None and loaded.task != spec.task:
        raise ValueError(f"the checkpoint was trained for task {loaded.task!r}, not {spec.task!r}")
    job = job or loaded.sha256[:12]
    backend = backend or LocalBackend()
    started = now()
    clock = time.perf_counter()
    chunks = spec.chunks()
    total = sum(len(pairs) for _, pairs in chunks)
    keys = [[(job, p.offset, p.pair, seed) for p in pairs] for seed, pairs in chunks]
    folder = JobFolder(out_dir) if out_dir is not None else None
    stored = _prepare_folder(folder, spec, loaded.sha256, job) if folder is not None else {}
    episodes = {key: stored[key] for unit in keys if all(k in stored for k in unit) for key in unit}
    todo = [u for u, unit in enumerate(keys) if not all(k in episodes for k in unit)]
    if should_stop is not None and todo and should_stop():
        return None
    eta = EtaClock(len(episodes), total)
    unit_of = {key: u for u in todo for key in keys[u]}
    reported: Counter[int] = Counter()  # episodes of each unit in flight counted before it is saved

    def early(record: dict) -> None:  # an episode of a unit in flight ended (not saved yet)
        unit = unit_of[episode_key(job, record)]
        if reported[unit] + 1 < len(keys[unit]) and on_progress is not None:
            reported[unit] += 1
            on_progress(eta.advance(1, record))

    results = backend.play(Work(job=job, spec=spec, loaded=loaded, source=Path(checkpoint)), todo, on_record=early)
    try:
        for result in results:
            fresh = {episode_key(job, r): r for r in result.records if episode_key(job, r) not in episodes}
            if folder is not None and fresh:
                folder.append_episodes([{"unit": result.unit, "record": r} for r in fresh.values()])
            episodes.update(fresh)
            reported.pop(result.unit, None)
            eta.advance(len(episodes) + sum(reported.values()) - eta.done)
            if on_progress is not None:
                on_progress(eta.progress(result.records[-1]))
            if should_stop is not None and len(episodes) < total and should_stop():
                return None
    finally:
        results.close()  # stops the backend's work in flight
    records = [episodes[key] for unit in keys for key in unit]
    model = summarise_model(loaded)
    summary = summarise(records, spec, submission={"kind": SubmissionKind.CHECKPOINT,
                                                   "name": spec.name or loaded.sha256[:12], **model.to_dict()},
                        planner=planner_settings(spec), started=started, seconds=time.perf_counter() - clock,
                        checkpoint_sha256=loaded.sha256)
    summary["provenance"]["backend"] = backend.describe()
    summary["provenance"].update(checkpoint_provenance(loaded))
    if folder is not None:
        folder.write_summary(summary)
    return summary


def planner_settings(spec: EvaluationSpec) -> dict:
    """The `planner` block of a checkpoint's summary: CEM settings and how it was run."""
    return {**CEMConfig(rollout_precision=spec.rollout_precision).to_dict(), "seeds": list(spec.seeds),
            "envs": spec.envs, "threads": spec.threads}


def checkpoint_provenance(loaded) -> dict:
    """What a checkpoint adds to its summary's provenance: its format and, for an ONNX
    checkpoint, the runtime that executed the submitted graphs."""
    extra = {"checkpoint_format": loaded.metadata["format"]}
    if loaded.metadata["format"] == ONNX_FORMAT:
        extra["onnxruntime"] = package_version("onnxruntime")
    return extra
