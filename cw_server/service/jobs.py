"""Checkpoint evaluation jobs: a durable queue on disk and one evaluation process per job.

A job is a checkpoint evaluation or a server-recorded action-stream run (kind "stream",
played by a session, see cw_server/eval/stream.py). The queue only schedules: it keeps
each job's record, state_dir/jobs/<id>/job.json (`cw_server.eval.job_folder`, rewritten
atomically on every transition, beside the submitted checkpoint.tar and the process's
log.txt), starts and reaps the processes, and answers from the results store
(cw_server.eval.store). The episodes, the progress and the summary are written into the
store by whoever plays the job, as they happen: a checkpoint job's own process
(`python -m cw_server.service.job_worker FOLDER --store ...`, the one pipeline of
cw_server.eval.driver), a stream run's session process. So `job_status` reads a job's
progress from the store, `job_result` its summary, and `results` every finished entry,
batch entries and baselines beside uploaded checkpoints. A job is done once its summary
is in the store (its process also writes it to the folder's metrics_summary.json, for
people and for rebuilding a damaged store, state_doctor.py).
Jobs run in their own process, so a crash or a cancel kills nothing else. Killing the
server loses no finished result: on start, queued and running jobs are queued again and
resume from the episodes the store holds.
A job process that dies while the server runs is started again the same way, at most
`retries` times, before the job fails; a model that fails (EXIT_MODEL_FAILED: NaN or
infinity out, a wrong shape) fails its job at once, since a restart would fail the same
way. Where its chunks are played is the job process's
backend (`--backend ray`: on a Ray cluster, which retries a lost chunk itself; a process
exiting with EXIT_CHUNK_FAILED spent those retries, and its job fails at once). Nothing
here waits for a process: cancel sends SIGTERM and `tick` reaps (and after a grace period
kills) it later.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import secrets
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from cw_client.shared.errors import Cancelled, FailedPrecondition, InvalidArgument, NotFound
from cw_client.shared.vocabulary import Split, SubmissionKind
from cw_server.eval.job_folder import JOB_FILE, JobFolder
from cw_server.eval.spec import EvaluationSpec, full_slice
from cw_server.eval.store import JobRecord, ResultStore, StoreError, Submission
from cw_server.provenance import now
from cw_server.service.access import Caller, may_see
from cw_server.service.disk import disk_error
from cw_server.service.limits import JobLimits, brief, is_int

log = logging.getLogger("cw_server.service")

PR_SET_PDEATHSIG = 1
QUEUED, RUNNING, DONE, FAILED, CANCELLED = "queued", "running", "done", "failed", "cancelled"
FINAL = (DONE, FAILED, CANCELLED)
LOG_TAIL_LINES = 20
KILL_AFTER_S = 10.0  # a terminated job process still alive after this is killed
EXIT_CHUNK_FAILED = 3  # job_worker: a chunk failed on every retry of the backend
EXIT_MODEL_FAILED = 4  # job_worker: the model failed (NaN, wrong shape): the same on every try


@dataclass
class Job:
    id: str
    name: str
    task: str
    spec: dict
    checkpoint_sha256: str | None  # None for a stream run
    total: int = 0  # episodes the job plays (pairs x seeds)
    state: str = QUEUED
    submitted: str = field(default_factory=now)
    started: str | None = None
    finished: str | None = None
    message: str | None = None
    owner: str | None = None  # the user who submitted it (None without authentication)
    published: bool = False  # listed by `results` for everyone, not only its owner
    restarts: int = 0  # automatic restarts after its process died
    kind: str = SubmissionKind.CHECKPOINT  # CHECKPOINT: an evaluation process plans; STREAM: a session's client acted
    split: str = Split.DEV  # the benchmark split it was scored on
    benchmark_version: str | None = None
    modalities: list[str] | None = None  # what a stream run's policy observed (a checkpoint's are in its config)


def die_with_parent() -> None:
    """In the child, before exec: ask Linux to SIGKILL it when the server dies, so a killed
    server never leaves an evaluation running unsupervised (a restarted server resumes the
    job itself). Elsewhere this is a no-op; the job folder's lock still keeps two processes
    from writing one job."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def spec_from_body(body: dict, task: str, threads: int, limits: JobLimits, *,
                   benchmark: str | None = None) -> EvaluationSpec:
    """The evaluation a `submit` (or `run_begin`) body asks for, on the pairs in `benchmark`,
    within `limits`; InvalidArgument for anything malformed or too large."""
    def ints(key: str):
        value = body.get(key)
        if value is None:
            return None
        if not isinstance(value, list) or not all(is_int(v) for v in value):
            raise InvalidArgument(f"{key} must be a list of ints; got {brief(value)}")
        return tuple(value)

    pairs = body.get("pairs_per_offset")
    if pairs is not None and not is_int(pairs):
        raise InvalidArgument(f"pairs_per_offset must be an int; got {brief(pairs)}")
    seeds = ints("seeds")
    limits.check(seeds=len(seeds or (0,)), pairs_per_offset=pairs, episodes=0)
    name = body.get("name")
    if name is not None and (not isinstance(name, str) or not 0 < len(name) <= 100):
        raise InvalidArgument("name must be a string of 1 to 100 characters")
    precision = body.get("rollout_precision", "float32")
    if not isinstance(precision, str):
        raise InvalidArgument("rollout_precision must be a string")
    arguments: dict[str, Any] = {"task": task, "pairs_per_offset": pairs, "threads": threads,
                                 "rollout_precision": precision, "name": name, "benchmark": benchmark}
    for key in ("offsets", "seeds"):
        if ints(key) is not None:
            arguments[key] = ints(key)
    try:
        spec = EvaluationSpec(**arguments)
    except ValueError as error:
        raise InvalidArgument(str(error)) from None
    limits.check(seeds=len(spec.seeds), pairs_per_offset=pairs, episodes=episodes(spec))
    return spec


def episodes(spec: EvaluationSpec) -> int:
    return len(spec.pairs()) * len(spec.seeds)


JOB_FIELDS = {f.name for f in fields(Job)}


def store_entry(job: Job, summary: dict) -> tuple[JobRecord, Submission]:
    """How a finished job's folder (its metrics_summary.json) is described in the results
    store, for a state dir from before the store or a store rebuilt from the folders; the
    slice is judged against the split the job was scored on."""
    benchmark, model = summary["benchmark"], summary["submission"]
    directory = job.spec.get("benchmark")
    full = full_slice(job.task, benchmark["pairs"], *([Path(directory)] if directory else []))
    record = JobRecord(id=job.id, task=job.task, benchmark_version=benchmark["version"],
                       offsets=tuple(benchmark["offsets"]), pairs=benchmark["pairs"], seeds=tuple(summary["seeds"]),
                       full=full, pairs_per_offset=benchmark["pairs_per_offset"],
                       split=benchmark.get("split", Split.DEV), planner=summary.get("planner", {}),
                       published=job.published)
    modalities = model.get("modalities") or job.modalities or ()
    submission = Submission(kind=job.kind, name=job.name, owner=job.owner, content_hash=model.get("content_hash"),
                            archive_sha256=job.checkpoint_sha256, modalities=tuple(modalities),
                            latent_dim=model.get("latent_dim"), parameters=model.get("parameters"))
    return record, submission


class JobQueue:
    """Durable job records plus at most `parallel` running evaluation processes; finished
    jobs land in `store`."""

    def __init__(self, directory: Path, store: ResultStore, *, parallel: int = 1, retries: int = 2,
                 backend: str = "local", ray_address: str | None = None) -> None:
        self.directory = directory
        self.directory.mkdir(parents=True, exist_ok=True)
        self.store = store
        self.parallel, self.retries = parallel, retries
        self.backend_args = ["--backend", backend] + (["--ray-address", ray_address] if ray_address else [])
        self.jobs: dict[str, Job] = {}
        self.running: dict[str, subprocess.Popen] = {}
        self.stopping: list[tuple[subprocess.Popen, float]] = []  # cancelled processes, SIGTERM time
        for path in sorted(self.directory.glob(f"*/{JOB_FILE}")):
            try:
                data = JobFolder(path.parent).read_job()
                job = Job(**{k: v for k, v in data.items() if k in JOB_FIELDS})  # older records: fewer fields
            except (ValueError, TypeError, AttributeError):
                continue  # a folder left by a crash before its first record: nothing was promised
            self.jobs[job.id] = job
            if job.state == RUNNING and job.kind == SubmissionKind.STREAM:  # its session died with the server
                if self.store.has_summary(job.id):
                    self._finish(job, DONE, None)
                else:
                    self._finish(job, CANCELLED, "the server stopped during the run; the episodes played are kept")
            elif job.state == RUNNING:
                job.state = QUEUED  # interrupted by a server stop: resume from the episodes in the store
                self._save(job)
            if job.state == DONE and not self.store.has_summary(job.id) and self.job_folder(job.id).has_summary():
                self._import(job)  # a state dir from before the store, or a store rebuilt (state_doctor)

    def job_folder(self, job_id: str) -> JobFolder:
        return JobFolder(self.directory / job_id)

    def folder(self, job_id: str) -> Path:
        """The job's folder as a path, for what hands it to another process or module."""
        return self.job_folder(job_id).path

    def new_id(self) -> str:
        return f"j-{secrets.token_hex(6)}"

    def add(self, job: Job) -> None:
        """Record a new job. When the disk cannot take its record, its folder goes (nothing of
        it is kept, not even a submitted checkpoint) and the typed error is raised (disk.py)."""
        try:
            self._save(job)
        except OSError as error:
            shutil.rmtree(self.folder(job.id), ignore_errors=True)
            raise disk_error(error, f"the record of job {job.id}") or error from None
        self.jobs[job.id] = job

    def begin_run(self, job: Job) -> None:
        """Record a stream run that a session plays now (no evaluation process)."""
        job.state, job.started = RUNNING, now()
        self.add(job)

    def finish_run(self, job_id: str) -> None:
        """A stream run's session wrote its summary: the job is done (unless cancelled meanwhile)."""
        job = self.jobs[job_id]
        if job.state not in FINAL:
            self._finish(job, DONE, None)

    def abandon_run(self, job_id: str, message: str) -> None:
        """A stream run whose session ended before its last episode: cancelled, never ranked."""
        job = self.jobs[job_id]
        if job.state not in FINAL:
            self._finish(job, CANCELLED, message)

    def _save(self, job: Job) -> None:
        self.job_folder(job.id).write_job(asdict(job))

    def _update(self, job: Job, **changes: Any) -> None:
        """Change the job on disk first, then here: a write the disk refuses changes nothing."""
        self.job_folder(job.id).write_job({**asdict(job), **changes})
        for name, value in changes.items():
            setattr(job, name, value)

    def get(self, job_id: str, caller: Caller) -> Job:
        """The job, NOT_FOUND when it does not exist or belongs to another user."""
        job = self.jobs.get(job_id)
        if job is None or not may_see(caller, job.owner):
            raise NotFound(f"no job {brief(job_id)}")
        return job

    def queued_by(self, owner: str | None) -> int:
        """Jobs of `owner` not yet finished (queued or running)."""
        return sum(1 for j in self.jobs.values() if j.owner == owner and j.state not in FINAL)

    def status(self, job_id: str, caller: Caller) -> dict:
        job = self.get(job_id, caller)
        progress = self.store.progress(job.id) or {"done": 0, "total": job.total}  # none yet: not started
        return {"job": job.id, "name": job.name, "task": job.task, "state": job.state, "progress": progress,
                "submitted": job.submitted, "started": job.started, "finished": job.finished,
                "message": job.message, "restarts": job.restarts, "published": job.published,
                "log_tail": self.log_tail(job.id)}

    def log_tail(self, job_id: str) -> list[str]:
        return self.job_folder(job_id).log_tail(LOG_TAIL_LINES)

    def result(self, job_id: str, caller: Caller) -> dict:
        job = self.get(job_id, caller)
        if job.state == CANCELLED:
            raise Cancelled(f"job {job.id} was cancelled")
        if job.state == FAILED:
            raise FailedPrecondition(f"job {job.id} failed: {job.message}")
        summary = self.store.summary(job.id) if job.state == DONE else None
        if summary is None:
            raise FailedPrecondition(f"job {job.id} is {job.state}; its result exists once it is done")
        return {"summary": summary}

    def cancel(self, job_id: str, caller: Caller) -> dict:
        """Cancel without waiting: the process gets SIGTERM now and is reaped by `tick`."""
        job = self.get(job_id, caller)
        if job.state not in FINAL:
            self._finish(job, CANCELLED, "cancelled by request")  # first: a full disk leaves the job running
            process = self.running.pop(job.id, None)
            if process is not None:
                process.terminate()
                self.stopping.append((process, time.monotonic()))
        return {"job": job.id, "state": job.state}

    def publish(self, job_id: str, caller: Caller, published: bool) -> dict:
        """List (or stop listing) a job in everyone's `results`; only its owner (or an admin) may."""
        job = self.get(job_id, caller)
        if job.published != published:
            self._update(job, published=published)
            if self.store.has_job(job.id):
                try:
                    self.store.set_published(job.id, published)
                except sqlite3.Error:
                    self._update(job, published=not published)
                    raise
        return {"job": job.id, "published": job.published}

    def results(self, caller: Caller) -> dict:
        """Every finished entry of the results store (checkpoint jobs, batch entries,
        baselines): published ones for everyone, unpublished ones for their owner."""
        return {"results": [row for row in self.store.entries() if row["published"] or may_see(caller, row["owner"])]}

    def _import(self, job: Job) -> None:
        """A finished job's folder summary (its episodes inside) into the store: the one place
        the queue reads a summary file, for a state dir from before the store or a store that
        state_doctor rebuilt. Jobs finished since write the store themselves."""
        summary = self.job_folder(job.id).read_summary()
        job.split = summary["benchmark"].get("split", job.split)
        job.benchmark_version = summary["benchmark"]["version"]
        record, submission = store_entry(job, summary)
        self.store.record_result(record, submission, summary, created=job.submitted, finished=job.finished or now())

    def _finish(self, job: Job, state: str, message: str | None) -> None:
        """Mark the job final: DONE only once its summary is in the store (its process put it
        there), and with the store's `published` made the queue's, which the owner may have
        changed while the job ran. A full or failing disk raises and changes nothing, so the
        job is finished again once it has passed."""
        finished = now()
        if state == DONE:
            try:
                if not self.store.has_summary(job.id):
                    raise StoreError("the store holds no summary of it")
                self.store.set_published(job.id, job.published)
            except (StoreError, sqlite3.Error) as error:
                if disk_error(error, "the results") is not None:
                    raise
                state, message = FAILED, f"its results could not be stored: {error}"
        self._update(job, state=state, message=message, finished=finished)

    def tick(self) -> None:
        """Reap finished processes and start queued jobs (called from the server loop)."""
        for job_id, process in list(self.running.items()):
            code = process.poll()
            if code is None:
                continue
            del self.running[job_id]
            try:
                self._exited(self.jobs[job_id], code)
            except (OSError, sqlite3.Error):  # a full disk: reaped again on the next tick
                self.running[job_id] = process
                log.warning("job %s exited but its record could not be written; retrying", job_id, exc_info=True)
        self._reap_stopping()
        queued = sorted((j for j in self.jobs.values() if j.state == QUEUED and j.kind == SubmissionKind.CHECKPOINT),
                        key=lambda j: (j.submitted, j.id))
        for job in queued[: max(0, self.parallel - len(self.running) - len(self.stopping))]:
            folder = self.job_folder(job.id)
            with open(folder.log_file, "ab") as output:
                self.running[job.id] = subprocess.Popen(
                    [sys.executable, "-m", "cw_server.service.job_worker", str(folder.path),
                     "--store", str(self.store.path), *self.backend_args],
                    stdout=output, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, preexec_fn=die_with_parent)
            job.state, job.started = RUNNING, job.started or now()  # even when unsaved: it runs, and a
            try:  # restarted server finds it queued on disk and resumes it
                self._save(job)
            except OSError:
                log.warning("job %s started but its record could not be written", job.id, exc_info=True)

    def _exited(self, job: Job, code: int) -> None:
        """The job's process exited with CODE: the job is done, queued again or failed."""
        if code == 0 and self.store.has_summary(job.id):
            self._finish(job, DONE, None)
            return
        tail = self.log_tail(job.id)
        last = tail[-1] if tail else "no log"
        if code == EXIT_MODEL_FAILED:
            self._finish(job, FAILED, f"the model failed (not retried: it would fail again): {last}")
            return
        reason = f"evaluation exited with status {code}: {last}"
        if job.restarts < self.retries and code != EXIT_CHUNK_FAILED:  # resume from the episodes in the store
            self._update(job, state=QUEUED, restarts=job.restarts + 1, message=f"restarted after: {reason}")
        else:
            self._finish(job, FAILED, reason)

    def _reap_stopping(self) -> None:
        """Forget cancelled processes that exited; kill those that outlived the grace period."""
        alive = []
        for process, since in self.stopping:
            if process.poll() is None:
                if time.monotonic() - since > KILL_AFTER_S:
                    process.kill()
                alive.append((process, since))
        self.stopping = alive

    def stop(self) -> None:
        """Stop running evaluations; their jobs stay `running` on disk and resume on restart."""
        processes = list(self.running.values()) + [process for process, _ in self.stopping]
        for process in processes:
            process.terminate()
        for process in processes:
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
        self.running.clear()
