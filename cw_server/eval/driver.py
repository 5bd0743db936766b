"""The one evaluation pipeline: a job's units played on a backend and written straight into
the results store, which is the record of every episode and the point a run resumes from.

Everything that plans episodes is driven here:
* a server's checkpoint job, in its own process (cw_server.service.job_worker, through
  `evaluation.evaluate_checkpoint`), into the server's store;
* `cw-server evaluate`, into a store in its output folder (the same function);
* every job of a batch, one after the other (`cw-server batch`, cw_server.eval.batch).

A job (`PlannedJob`) is what the store records of it (`JobRecord`, `Submission`), what is
played (`EvaluationSpec`, split into units by `spec.chunks()`: one planner seed and one
lockstep batch of `envs` pairs) and the `Work` a backend plays (cw_server.eval.backends: a
loaded checkpoint or a baseline's name, on the one `Backend` type, local or Ray).
`Driver.run(job)`:
1. opens the job in the store (`open_job`: opening it again, when a run resumes, must
   describe the same job) and asks the store which episodes it holds;
2. hands the backend the units with an episode not stored yet, and writes each unit's
   records in one transaction as the backend hands it back (`add_episodes`): a kill loses
   at most the units in flight, a unit stored twice counts once, and a resumed run plans
   exactly the batches an uninterrupted one does, so it ends with identical records;
3. computes the summary from the stored episodes (cw_client.shared.metrics, through
   `summary.summarise`) and stores it (`finish`); what the store then returns
   (`ResultStore.summary`) is the job's summary, for whoever writes or serves it.

Progress: `on_episode(job, record)` hears of every episode as it ends (a batch prints a
line); `on_progress(job, progress)` of the job's count with an ETA, in which a unit's last
episode is counted only once the unit is stored, so a count never promises an episode a
kill could lose, however many units are in flight (Ray plays several at once).
`should_stop()` is asked between units (a cancelled run): `run` then returns None.
"""
from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from cw_client.shared.vocabulary import SubmissionKind
from cw_server.eval.backends.base import Backend, Work
from cw_server.eval.progress import EtaClock, Progress
from cw_server.eval.spec import EvaluationSpec, full_slice
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.eval.summary import summarise
from cw_server.provenance import now

EpisodeKey = tuple[int, int, int]  # (offset, wire pair, planner seed): the store's key within a job


@dataclass(frozen=True)
class PlannedJob:
    """One job as the driver plays it; `work()` makes what the backend plays when the job's
    turn comes (a batch loads each checkpoint then, not all of them at once)."""

    record: JobRecord
    submission: Submission
    spec: EvaluationSpec
    summary_submission: dict  # the summary's `submission` block
    source: str  # what plays: a baseline's name or a checkpoint's path
    work: Callable[[], Work]
    provenance: dict = field(default_factory=dict)  # added to the summary's (a checkpoint's format)

    @property
    def id(self) -> str:
        return self.record.id

    def unit_keys(self) -> list[list[EpisodeKey]]:
        """The store keys of each unit's episodes, in the order `spec.chunks()` plays them."""
        return [[(p.offset, p.pair, seed) for p in pairs] for seed, pairs in self.spec.chunks()]

    def pending(self, stored: set[EpisodeKey]) -> list[int]:
        """The units with an episode not in `stored`."""
        return [index for index, keys in enumerate(self.unit_keys()) if not set(keys) <= stored]


def job_record(job_id: str, spec: EvaluationSpec, planner: dict, *, split: str, benchmark_version: str,
               published: bool = False) -> JobRecord:
    """How a job playing `spec` is recorded in the store: exactly which pairs it plays, and
    whether that is every pair of every offset of the split (`full`)."""
    pairs = {str(o): [p.pair for p in spec.pairs() if p.offset == o] for o in spec.offsets}
    return JobRecord(id=job_id, task=spec.task, benchmark_version=benchmark_version, offsets=spec.offsets,
                     pairs=pairs, seeds=spec.seeds, full=full_slice(spec.task, pairs, spec.directory),
                     pairs_per_offset=spec.pairs_per_offset, split=split, planner=planner, published=published)


OnEpisode = Callable[[PlannedJob, dict], None]
OnProgress = Callable[[PlannedJob, Progress], None]


class Driver:
    """Plays jobs on `backend` into `store` (see the module docstring)."""

    def __init__(self, store: ResultStore, backend: Backend, *, on_episode: OnEpisode | None = None,
                 on_progress: OnProgress | None = None, should_stop: Callable[[], bool] | None = None) -> None:
        self.store, self.backend = store, backend
        self.on_episode, self.on_progress, self.should_stop = on_episode, on_progress, should_stop
        self.started: dict[str, str] = {}
        self.seconds: dict[str, float] = {}

    def open(self, job: PlannedJob) -> list[int] | None:
        """Record the job in the store (a resumed one is checked to be the same job); the
        units it still has to play, or None when its summary is stored already."""
        self.started[job.id] = now()
        self.store.open_job(job.record, job.submission, created=self.started[job.id])
        if self.store.has_summary(job.id):
            return None
        return job.pending(self.store.episode_keys(job.id))

    def run(self, job: PlannedJob) -> dict | None:
        """Open, play and finish one job; its stored summary, or None when stopped."""
        pending = self.open(job)
        if pending is None:
            return self.store.summary(job.id)
        if not self.play(job, pending):
            return None
        return self.finish(job)

    def play(self, job: PlannedJob, units: list[int]) -> bool:
        """Play `units` of `job`, each stored as it comes back; False when `should_stop()`
        turned true between units (what is stored stays)."""
        clock = time.perf_counter()
        try:
            return self._play(job, units)
        finally:
            self.seconds[job.id] = self.seconds.get(job.id, 0.0) + time.perf_counter() - clock

    def _play(self, job: PlannedJob, units: list[int]) -> bool:
        keys = job.unit_keys()
        eta = EtaClock(len(self.store.episode_keys(job.id)), job.record.total)
        if self.on_progress is not None:
            self.on_progress(job, eta.progress())
        if not units:
            return True
        if self.should_stop is not None and self.should_stop():
            return False
        unit_of = {key: unit for unit in units for key in keys[unit]}
        unsaved: Counter[int] = Counter()  # episodes of each unit in flight counted before it is stored

        def ended(record: dict) -> None:  # an episode of a unit in flight ended (not stored yet)
            if self.on_episode is not None:
                self.on_episode(job, record)
            unit = unit_of[int(record["offset"]), int(record["pair"]), int(record["seed"])]
            if unsaved[unit] + 1 < len(keys[unit]) and self.on_progress is not None:
                unsaved[unit] += 1
                self.on_progress(job, eta.advance(1, record))

        results = self.backend.play(job.work(), units, on_record=ended)
        try:
            for result in results:
                self.store.add_episodes(job.id, result.records)  # one transaction: the unit is in, or it is not
                unsaved.pop(result.unit, None)
                stored = len(self.store.episode_keys(job.id))
                eta.advance(stored + sum(unsaved.values()) - eta.done)
                if self.on_progress is not None:
                    self.on_progress(job, eta.progress(result.records[-1]))
                if self.should_stop is not None and stored < job.record.total and self.should_stop():
                    return False
        finally:
            results.close()  # stops the backend's work in flight
        return True

    def finish(self, job: PlannedJob) -> dict:
        """The job's summary from its stored episodes, stored; returned as the store holds it.
        `seconds` counts this process's time playing it."""
        summary = summarise(self.store.episodes(job.id), job.spec, submission=job.summary_submission,
                            planner=job.record.planner, started=self.started.get(job.id) or now(),
                            seconds=self.seconds.get(job.id, 0.0), checkpoint_sha256=job.submission.archive_sha256)
        if job.submission.kind == SubmissionKind.CHECKPOINT:
            summary["provenance"]["backend"] = self.backend.describe()
        summary["provenance"].update(job.provenance)
        self.store.finish(job.id, summary, finished=now())
        stored = self.store.summary(job.id)
        assert stored is not None  # just stored
        return stored
