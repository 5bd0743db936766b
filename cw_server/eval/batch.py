"""Batch scoring: many submissions (checkpoints and built-in baselines) over tasks, offsets
and seeds, into the results store, resumable, with progress and an ETA.

`run_batch` plans one store job per (submission, task) of a `BatchSpec`, named by a digest
of the batch's name, the submission (a checkpoint by its content hash) and the evaluation,
so running the same spec again resumes: jobs whose summary is stored are skipped, and so is
every unit (a planner seed and a lockstep batch of pairs, EvaluationSpec.chunks) whose
episodes are all in the store already. Each finished unit is committed in one transaction
as it ends, so a SIGKILL loses at most the units in flight and duplicates nothing; a job's
summary is computed from its stored episodes (cw_client.shared.metrics, as for every job) once
the last one is in.

Execution goes through one function, `run_local` (every unit in this process, in order), or
`on_execution_backend(...)` (checkpoint units on an execution backend such as Ray),
passed to `run_batch` as `backend`: a backend gets the pending units and two callbacks,
plays each unit with `players.make_player(...)`, and calls `on_unit(unit, records)` in
the driver's process as units finish (in any order) and `on_episode(unit, record)` as
episodes end. Units are plain picklable values, so another backend can ship them to other
processes or machines and return the records; the store is written only by the driver.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from cw_client.shared import leaderboard
from cw_client.shared.progress import format_eta
from cw_client.shared.vocabulary import SubmissionKind
from cw_server.data.pairs import Pair
from cw_server.eval.backends.base import Backend as ExecutionBackend
from cw_server.eval.backends.base import Work
from cw_server.eval.baselines import BASELINES
from cw_server.eval.batch_spec import BatchSpec, BatchSpecError
from cw_server.eval.evaluation import planner_settings, summarise
from cw_server.eval.players import Player, load_planned, make_player
from cw_server.eval.progress import EtaClock
from cw_server.eval.spec import EvaluationSpec, full_slice
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.model.identity import ModelSummary, identify
from cw_server.provenance import now


@dataclass(frozen=True)
class WorkUnit:
    """One unit of one job: what a backend plays. `source` is a baseline's name or a
    checkpoint's path, `content_hash` what that checkpoint must hash to."""

    job: str
    kind: str
    source: str
    spec: EvaluationSpec
    index: int  # into spec.chunks()
    content_hash: str | None = None

    def chunk(self) -> tuple[int, list[Pair]]:
        return self.spec.chunks()[self.index]


OnUnit = Callable[[WorkUnit, list[dict]], None]
OnEpisode = Callable[[WorkUnit, dict], None]
Backend = Callable[[Sequence[WorkUnit], OnUnit, OnEpisode], None]


def run_local(units: Sequence[WorkUnit], on_unit: OnUnit, on_episode: OnEpisode) -> None:
    """Today's execution: every unit in this process, in order, one player (a loaded
    checkpoint and its environments) kept while consecutive units belong to its job."""
    player: Player | None = None
    job = None
    try:
        for unit in units:
            if player is None or unit.job != job:
                if player is not None:
                    player.close()
                    player = None
                player = make_player(unit.kind, unit.source, unit.spec, expected_content_hash=unit.content_hash)
                job = unit.job
            seed, pairs = unit.chunk()

            def report(record: dict, unit: WorkUnit = unit) -> None:
                on_episode(unit, record)

            on_unit(unit, player.play(seed, pairs, on_record=report))
    finally:
        if player is not None:
            player.close()



def on_execution_backend(backend: ExecutionBackend) -> Backend:
    """A batch backend that plays checkpoint units through an execution backend
    (cw_server.eval.backends: `ray` plays them on a cluster, one actor per free CPU, each
    holding one model and one simulator set); baselines, which load no model, play here
    with `run_local`. Each checkpoint is loaded (safely) once here and refused unless its
    content hash is the planned one; the backend ships its validated bytes, never a path.
    Episodes are reported to `on_episode` as the backend hears of them (Ray: as each ends
    in its actor), so progress prints per episode as with `run_local`."""

    def run(units: Sequence[WorkUnit], on_unit: OnUnit, on_episode: OnEpisode) -> None:
        run_local([u for u in units if u.kind != SubmissionKind.CHECKPOINT], on_unit, on_episode)
        by_job: dict[str, list[WorkUnit]] = {}
        for unit in units:
            if unit.kind == SubmissionKind.CHECKPOINT:
                by_job.setdefault(unit.job, []).append(unit)
        for job, job_units in by_job.items():
            first = job_units[0]
            loaded = load_planned(first.source, first.spec, first.content_hash)
            by_index = {u.index: u for u in job_units}
            by_key = {(p.offset, p.pair, seed): u for u in job_units for seed, pairs in [u.chunk()] for p in pairs}

            def report(record: dict, by_key: dict[tuple[int, int, int], WorkUnit] = by_key) -> None:
                on_episode(by_key[record["offset"], record["pair"], record["seed"]], record)

            results = backend.play(Work(job=job, spec=first.spec, loaded=loaded, source=Path(first.source)),
                                   list(by_index), on_record=report)
            try:
                for result in results:
                    on_unit(by_index[result.unit], result.records)
            finally:
                results.close()

    return run

@dataclass(frozen=True)
class PlannedJob:
    record: JobRecord
    submission: Submission
    spec: EvaluationSpec
    kind: str
    source: str
    summary_submission: dict  # the summary's `submission` block

    def units(self, stored: set[tuple[int, int, int]]) -> list[WorkUnit]:
        """The units with an episode not yet in `stored` ((offset, pair, seed) keys)."""
        return [WorkUnit(job=self.record.id, kind=self.kind, source=self.source, spec=self.spec, index=index,
                         content_hash=self.submission.content_hash)
                for index, (seed, pairs) in enumerate(self.spec.chunks())
                if not {(p.offset, p.pair, seed) for p in pairs} <= stored]


def job_id(batch: BatchSpec, identity: dict, spec: EvaluationSpec) -> str:
    """Stable across re-runs of the same batch: what makes resuming find its jobs again. The
    pairs are named by their benchmark version, not their folder's path, so a test split
    moved to another folder resumes too."""
    played = {**spec.to_dict(), "benchmark": None}
    text = json.dumps({"batch": batch.name, "split": batch.split, "submission": identity, "spec": played,
                       "benchmark": batch.manifest()["benchmark_version"]}, sort_keys=True)
    return "b-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def _job_record(batch: BatchSpec, identity: dict, spec: EvaluationSpec, planner: dict) -> JobRecord:
    pairs = {str(o): [p.pair for p in spec.pairs() if p.offset == o] for o in spec.offsets}
    return JobRecord(id=job_id(batch, identity, spec), task=spec.task,
                     benchmark_version=batch.manifest()["benchmark_version"], offsets=spec.offsets, pairs=pairs,
                     seeds=spec.seeds, full=full_slice(spec.task, pairs, batch.directory),
                     pairs_per_offset=spec.pairs_per_offset, split=batch.split, planner=planner,
                     published=batch.publish)


def _checkpoint_tasks(batch: BatchSpec, name: str, tasks: tuple[str, ...] | None, model: ModelSummary
                      ) -> tuple[str, ...]:
    chosen = tasks or ((model.task,) if model.task is not None else batch.tasks)
    wrong = [t for t in chosen if model.task is not None and t != model.task]
    if wrong:
        raise BatchSpecError(f"checkpoint {name!r} was trained for {model.task!r}; it cannot be scored on {wrong}")
    return chosen


def plan(batch: BatchSpec) -> list[PlannedJob]:
    """Every (submission, task) job of the batch; checkpoints are loaded (safely) once here
    for their identity and config summary."""
    jobs = []
    for name in batch.baselines:
        for task in batch.tasks:
            spec = batch.evaluation(task, name=name)
            planner = {"baseline": name, "seeds": list(spec.seeds)}
            modalities = BASELINES[name].modalities
            jobs.append(PlannedJob(
                record=_job_record(batch, {"baseline": name}, spec, planner),
                submission=Submission(kind=SubmissionKind.BASELINE, name=name, owner=batch.owner,
                                      modalities=modalities),
                spec=spec, kind=SubmissionKind.BASELINE, source=name,
                summary_submission={"kind": SubmissionKind.BASELINE, "name": name, "modalities": list(modalities)}))
    for entry in batch.checkpoints:
        model = identify(entry.path)
        for task in _checkpoint_tasks(batch, entry.name, entry.tasks, model):
            spec = batch.evaluation(task, name=entry.name, rollout_precision=entry.rollout_precision)
            identity = {"checkpoint": model.content_hash, "name": entry.name,
                        **({"family": entry.family} if entry.family is not None else {})}
            jobs.append(PlannedJob(
                record=_job_record(batch, identity, spec, planner_settings(spec)),
                submission=Submission(kind=SubmissionKind.CHECKPOINT, name=entry.name, owner=batch.owner,
                                      content_hash=model.content_hash, archive_sha256=model.archive_sha256,
                                      modalities=model.modalities, latent_dim=model.latent_dim,
                                      parameters=model.parameters, family=entry.family),
                spec=spec, kind=SubmissionKind.CHECKPOINT, source=str(entry.path),
                summary_submission={"kind": SubmissionKind.CHECKPOINT, "name": entry.name, **model.to_dict()}))
    return jobs


class _Driver:
    """The batch's bookkeeping in the driver process: store writes, summaries, progress."""

    def __init__(self, store: ResultStore, jobs: dict[str, PlannedJob], started: dict[str, str], out: TextIO) -> None:
        self.store, self.jobs, self.started, self.out = store, jobs, started, out
        self.pending: dict[str, int] = {}
        self.seconds: dict[str, float] = {}
        self.clock = EtaClock(0, 0)
        self.last = time.perf_counter()

    def on_episode(self, unit: WorkUnit, record: dict) -> None:
        progress = self.clock.advance(1)
        share = progress.done / progress.total if progress.total else 1.0
        outcome = f"solved in {record['steps']} steps" if record["success"] else f"not solved ({record['steps']} steps)"
        print(f"{progress.done:>6}/{progress.total} episodes {share:>4.0%}  {format_eta(progress.eta_s)}  "
              f"{unit.spec.name} {unit.spec.task} offset {record['offset']} pair {record['pair']} "
              f"seed {record['seed']}: {outcome}", file=self.out, flush=True)

    def on_unit(self, unit: WorkUnit, records: list[dict]) -> None:
        now_s = time.perf_counter()
        self.seconds[unit.job] = self.seconds.get(unit.job, 0.0) + now_s - self.last
        self.last = now_s
        self.store.add_episodes(unit.job, records)  # one transaction: the unit is in, or it is not
        self.pending[unit.job] -= 1
        if self.pending[unit.job] == 0:
            self.finish(unit.job)

    def finish(self, job_id: str) -> None:
        """The job's summary from its stored episodes; `seconds` counts this process's time."""
        job = self.jobs[job_id]
        summary = summarise(self.store.episodes(job_id), job.spec, submission=job.summary_submission,
                            planner=job.record.planner, started=self.started[job_id],
                            seconds=self.seconds.get(job_id, 0.0), checkpoint_sha256=job.submission.archive_sha256)
        self.store.finish(job_id, summary, finished=now())


def run_batch(batch: BatchSpec, store: ResultStore, *, backend: Backend = run_local,
              out: TextIO | None = None) -> list[dict]:
    """Score the batch into `store` (resuming what is there) and return the boards of its
    tasks and split (cw_client.shared.leaderboard), every entry of the store on them included.
    Progress goes to `out`, by default to whatever sys.stderr is when it runs."""
    out = out or sys.stderr
    jobs = {job.record.id: job for job in plan(batch)}
    driver = _Driver(store, jobs, {}, out)
    units: list[WorkUnit] = []
    finished_late = []
    stored = total = 0
    for job_id, job in jobs.items():
        driver.started[job_id] = now()
        store.open_job(job.record, job.submission, created=driver.started[job_id])
        keys = store.episode_keys(job_id)
        stored, total = stored + len(keys), total + job.record.total
        if store.has_summary(job_id):
            continue
        pending = job.units(keys)
        driver.pending[job_id] = len(pending)
        units += pending
        if not pending:
            finished_late.append(job_id)  # killed after its last unit, before its summary
    driver.clock = EtaClock(stored, total)  # the ETA extrapolates only what is played now
    for job_id in finished_late:
        driver.finish(job_id)
    print(f"batch {batch.name!r}: {len(jobs)} jobs, {total} episodes, {stored} already in {store.path}; "
          f"{len(units)} units to play", file=out, flush=True)
    driver.last = time.perf_counter()
    backend(units, driver.on_unit, driver.on_episode)
    return leaderboard.boards([row for row in store.entries() if row["task"] in batch.tasks], split=batch.split)
