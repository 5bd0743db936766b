"""Score a world-model checkpoint on held-out pairs by planning with it: the benchmark's job.

The checkpoint is loaded in the safe format (no submitted code runs; the reference format or
an ONNX checkpoint of any architecture, cw_server.model.kinds), environments are
made with exactly the modalities the model consumes, and the selected pairs are played
closed-loop with the CEM planner, once per planner seed. The result is the standard
metrics summary (cw_client.shared.metrics) plus provenance, so a checkpoint job and an
action-stream run are scored by the same code.

`evaluate_checkpoint` is what a server's checkpoint job runs (in its own process,
cw_server.service.job_worker, into the server's results store) and what `cw-server
evaluate` runs (into a store in its output folder). Both go through the one pipeline,
cw_server.eval.driver, as every job of a batch does: the episodes are played by the
backend (cw_server.eval.backends: in this process by default, or on a Ray cluster) unit by
unit, each finished unit is written into the results store in one transaction, and a
re-run resumes from what the store holds, so a killed evaluation loses at most the units
in flight and ends with the records of an uninterrupted one. The summary is computed from
the stored episodes once the last one is in, lists them in the order they are played
whatever the backend, and is written to the output folder's `metrics_summary.json`
(`JobFolder`) from the store, once, at the end.

The summary's `submission` names the checkpoint by its archive sha256 and by its content
hash (cw_server.model.identity) with its modalities, latent size and parameter count;
`benchmark` names the split and the benchmark version.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from cw_client.shared.vocabulary import SubmissionKind
from cw_server.data.pairs import MANIFEST_PATH, read_manifest, split_of
from cw_server.eval.backends.base import Backend, Work
from cw_server.eval.backends.local import LocalBackend
from cw_server.eval.driver import Driver, PlannedJob, job_record
from cw_server.eval.job_folder import JobFolder
from cw_server.eval.progress import Progress
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.store import MEMORY, STORE_FILE, ResultStore, StoreError, Submission
from cw_server.model.identity import summarise as summarise_model
from cw_server.model.kinds import load_world_model
from cw_server.model.onnx.format import FORMAT as ONNX_FORMAT
from cw_server.planning.cem import CEMConfig
from cw_server.provenance import package_version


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


def checkpoint_job(job_id: str, spec: EvaluationSpec, loaded, source: str | os.PathLike, *,
                   owner: str | None = None, published: bool = False) -> PlannedJob:
    """The job that plans with `loaded` (read from `source`) on `spec`, named `job_id`: its
    store record on the split and benchmark version of the spec's pairs, and its submission,
    named by the spec's name or else the archive's sha256."""
    manifest = read_manifest(spec.directory / MANIFEST_PATH.name)
    model = summarise_model(loaded)
    name = spec.name or loaded.sha256[:12]
    work = Work(job=job_id, spec=spec, loaded=loaded, source=Path(source))
    return PlannedJob(
        record=job_record(job_id, spec, planner_settings(spec), split=split_of(manifest),
                          benchmark_version=manifest["benchmark_version"], published=published),
        submission=Submission(kind=SubmissionKind.CHECKPOINT, name=name, owner=owner, content_hash=model.content_hash,
                              archive_sha256=loaded.sha256, modalities=model.modalities, latent_dim=model.latent_dim,
                              parameters=model.parameters),
        spec=spec, summary_submission={"kind": SubmissionKind.CHECKPOINT, "name": name, **model.to_dict()},
        source=str(source), work=lambda: work, provenance=checkpoint_provenance(loaded))


def evaluate_checkpoint(checkpoint: str | os.PathLike, spec: EvaluationSpec, out_dir: Path | None = None, *,
                        store: ResultStore | None = None, backend: Backend | None = None, job: str | None = None,
                        owner: str | None = None, published: bool = False,
                        on_progress: Callable[[Progress], None] | None = None,
                        should_stop: Callable[[], bool] | None = None) -> dict | None:
    """The metrics summary of `checkpoint` on `spec`, its units played by `backend` (default:
    in this process) into `store` (default: a store in `out_dir`, results.sqlite, which a
    re-run resumes from; without out_dir, one in memory), and written to
    out_dir/metrics_summary.json when given. `job` names the job in the store (default: the
    checkpoint's digest), `owner` and `published` its submission there. `on_progress`
    hears of the progress as it starts and as episodes finish (driver.Driver). Returns None
    when `should_stop()` turned true between units (cancelled); raises ChunkFailed when a
    unit could not be played within the backend's retries, and ValueError when out_dir
    holds an evaluation of another spec or checkpoint."""
    loaded = load_world_model(checkpoint, threads=spec.threads)  # validated once, wherever episodes play
    if loaded.task is not None and loaded.task != spec.task:
        raise ValueError(f"the checkpoint was trained for task {loaded.task!r}, not {spec.task!r}")
    planned = checkpoint_job(job or loaded.sha256[:12], spec, loaded, checkpoint, owner=owner, published=published)
    folder = JobFolder(out_dir) if out_dir is not None else None
    own = store is None
    if store is None:
        if folder is not None:
            folder.path.mkdir(parents=True, exist_ok=True)
        store = ResultStore(folder.path / STORE_FILE if folder is not None else MEMORY)
    try:
        if own and folder is not None and set(store.job_ids()) - {planned.id}:
            raise ValueError(f"{folder.path} holds an evaluation of another spec or checkpoint; use a new folder")
        driver = Driver(store, backend or LocalBackend(), should_stop=should_stop,
                        on_progress=None if on_progress is None else lambda _job, progress: on_progress(progress))
        try:
            summary = driver.run(planned)
        except StoreError as error:
            if own and folder is not None:
                raise ValueError(f"{folder.path} holds an evaluation of another spec or checkpoint; use a new "
                                 f"folder ({error})") from None
            raise
        if summary is not None and folder is not None:
            folder.write_summary(summary)
        return summary
    finally:
        if own:
            store.close()
