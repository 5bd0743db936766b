"""Batch scoring: many submissions (checkpoints and built-in baselines) over tasks, offsets
and seeds, into the results store, resumable, with progress and an ETA.

`run_batch` plans one store job per (submission, task) of a `BatchSpec`, named by a digest
of the batch's name, the submission (a checkpoint by its content hash) and the evaluation,
so running the same spec again resumes: jobs whose summary is stored are skipped, and so is
every unit (a planner seed and a lockstep batch of pairs, EvaluationSpec.chunks) whose
episodes are all in the store already. The jobs are then played one after the other by
the one pipeline (cw_server.eval.driver, as a server's checkpoint job is): each finished
unit is committed in one transaction as it ends, so a SIGKILL loses at most the units in
flight and duplicates nothing, and a job's summary is computed from its stored episodes
(cw_client.shared.metrics, as for every job) once the last one is in.

Where the units play is the backend's business (cw_server.eval.backends, the one Backend
type: `local` plays everything in this process; `ray` plays checkpoint units on a cluster
and baselines here). Each checkpoint is loaded (safely) when its job's turn comes and
refused unless its content hash is the planned one; a remote backend ships its validated
bytes, never a path. Episodes are reported as the backend hears of them (Ray: as each
ends in its actor), so progress prints one line per episode on every backend.
"""
from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from cw_client.shared import leaderboard
from cw_client.shared.progress import format_eta
from cw_client.shared.vocabulary import SubmissionKind
from cw_server.eval.backends.base import Backend, Work
from cw_server.eval.backends.local import LocalBackend
from cw_server.eval.baselines import BASELINES
from cw_server.eval.batch_spec import BatchSpec, BatchSpecError
from cw_server.eval.driver import Driver, PlannedJob, job_record
from cw_server.eval.evaluation import checkpoint_provenance, planner_settings
from cw_server.eval.players import load_planned
from cw_server.eval.progress import EtaClock
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.model.identity import ModelSummary
from cw_server.model.identity import summarise as summarise_model
from cw_server.model.kinds import load_world_model


def job_id(batch: BatchSpec, identity: dict, spec: EvaluationSpec) -> str:
    """Stable across re-runs of the same batch: what makes resuming find its jobs again. The
    pairs are named by their benchmark version, not their folder's path, so a test split
    moved to another folder resumes too."""
    played = {**spec.to_dict(), "benchmark": None}
    text = json.dumps({"batch": batch.name, "split": batch.split, "submission": identity, "spec": played,
                       "benchmark": batch.manifest()["benchmark_version"]}, sort_keys=True)
    return "b-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def _job_record(batch: BatchSpec, identity: dict, spec: EvaluationSpec, planner: dict) -> JobRecord:
    return job_record(job_id(batch, identity, spec), spec, planner, split=batch.split,
                      benchmark_version=batch.manifest()["benchmark_version"], published=batch.publish)


def _checkpoint_tasks(batch: BatchSpec, name: str, tasks: tuple[str, ...] | None, model: ModelSummary
                      ) -> tuple[str, ...]:
    chosen = tasks or ((model.task,) if model.task is not None else batch.tasks)
    wrong = [t for t in chosen if model.task is not None and t != model.task]
    if wrong:
        raise BatchSpecError(f"checkpoint {name!r} was trained for {model.task!r}; it cannot be scored on {wrong}")
    return chosen


def _given(work: Work) -> Callable[[], Work]:
    return lambda: work


def _planned_work(job: str, spec: EvaluationSpec, source: Path, content_hash: str) -> Callable[[], Work]:
    """What a checkpoint job plays, loaded when its turn comes (refused unless its content
    hash is still the planned one: the file must be what was planned)."""
    return lambda: Work(job=job, spec=spec, loaded=load_planned(str(source), spec, content_hash), source=source)


def plan(batch: BatchSpec) -> list[PlannedJob]:
    """Every (submission, task) job of the batch; checkpoints are loaded (safely) once here
    for their identity, config summary and format, and again when their job is played."""
    jobs = []
    for name in batch.baselines:
        for task in batch.tasks:
            spec = batch.evaluation(task, name=name)
            planner = {"baseline": name, "seeds": list(spec.seeds)}
            modalities = BASELINES[name].modalities
            record = _job_record(batch, {"baseline": name}, spec, planner)
            work = Work(job=record.id, spec=spec, baseline=name)
            jobs.append(PlannedJob(
                record=record,
                submission=Submission(kind=SubmissionKind.BASELINE, name=name, owner=batch.owner,
                                      modalities=modalities),
                spec=spec, source=name, work=_given(work),
                summary_submission={"kind": SubmissionKind.BASELINE, "name": name, "modalities": list(modalities)}))
    for entry in batch.checkpoints:
        loaded = load_world_model(entry.path)
        model, provenance = summarise_model(loaded), checkpoint_provenance(loaded)
        del loaded
        for task in _checkpoint_tasks(batch, entry.name, entry.tasks, model):
            spec = batch.evaluation(task, name=entry.name, rollout_precision=entry.rollout_precision)
            identity = {"checkpoint": model.content_hash, "name": entry.name,
                        **({"family": entry.family} if entry.family is not None else {})}
            record = _job_record(batch, identity, spec, planner_settings(spec))
            jobs.append(PlannedJob(
                record=record,
                submission=Submission(kind=SubmissionKind.CHECKPOINT, name=entry.name, owner=batch.owner,
                                      content_hash=model.content_hash, archive_sha256=model.archive_sha256,
                                      modalities=model.modalities, latent_dim=model.latent_dim,
                                      parameters=model.parameters, family=entry.family),
                spec=spec, source=str(entry.path),
                work=_planned_work(record.id, spec, Path(entry.path), model.content_hash),
                summary_submission={"kind": SubmissionKind.CHECKPOINT, "name": entry.name, **model.to_dict()},
                provenance=provenance))
    return jobs


def run_batch(batch: BatchSpec, store: ResultStore, *, backend: Backend | None = None,
              out: TextIO | None = None) -> list[dict]:
    """Score the batch into `store` (resuming what is there) on `backend` (default: this
    process) and return the boards of its tasks and split (cw_client.shared.leaderboard),
    every entry of the store on them included. Progress goes to `out`, by default to
    whatever sys.stderr is when it runs: one line per episode, with the batch's ETA."""
    out = out or sys.stderr
    jobs = plan(batch)
    clock = EtaClock(0, 0)

    def printed(job: PlannedJob, record: dict) -> None:
        progress = clock.advance(1)
        share = progress.done / progress.total if progress.total else 1.0
        outcome = f"solved in {record['steps']} steps" if record["success"] else f"not solved ({record['steps']} steps)"
        print(f"{progress.done:>6}/{progress.total} episodes {share:>4.0%}  {format_eta(progress.eta_s)}  "
              f"{job.spec.name} {job.spec.task} offset {record['offset']} pair {record['pair']} "
              f"seed {record['seed']}: {outcome}", file=out, flush=True)

    driver = Driver(store, backend or LocalBackend(), on_episode=printed)
    pending: dict[str, list[int]] = {}
    stored = total = 0
    for job in jobs:
        units = driver.open(job)
        stored, total = stored + len(store.episode_keys(job.id)), total + job.record.total
        if units is not None:
            pending[job.id] = units  # [] when killed after its last unit, before its summary
    clock = EtaClock(stored, total)  # the ETA extrapolates only what is played now
    print(f"batch {batch.name!r}: {len(jobs)} jobs, {total} episodes, {stored} already in {store.path}; "
          f"{sum(len(units) for units in pending.values())} units to play", file=out, flush=True)
    for job in jobs:
        if job.id in pending:
            driver.play(job, pending[job.id])
            driver.finish(job)
    return leaderboard.boards([row for row in store.entries() if row["task"] in batch.tasks], split=batch.split)
