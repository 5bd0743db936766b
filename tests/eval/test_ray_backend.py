"""Scoring on Ray: a real local Ray instance (2 CPUs, started once for this module) plays a
small job of the reference checkpoint, and the records must be those of the local backend,
also when a worker process is killed in the middle of the job.

Ray starts slowly on a busy machine: nothing here is timed, waits have generous deadlines.
"""
from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import tempfile
import time
from collections.abc import Generator, Iterable

import pytest

from cw_server.eval.backends import make_backend
from cw_server.eval.backends.base import Backend, ChunkFailed, ChunkResult, Work, episode_key
from cw_server.eval.evaluation import evaluate_checkpoint
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.store import STORE_FILE, ResultStore
from cw_server.model.checkpoint import pack_checkpoint
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK
from cw_server.service.jobs import DONE, FINAL, Job, JobQueue

ray = pytest.importorskip("ray", reason="the ray backend needs Ray: pip install '.[cluster]'")

# 2 units (one per offset), so a job has a chunk still to play after its first one finished.
SPEC = EvaluationSpec(task=REFERENCE_TASK, offsets=(12, 24), pairs_per_offset=1, envs=1, threads=1)
TIMING = {"plan_ms_median"}


@pytest.fixture(scope="module")
def cluster():
    temp = tempfile.mkdtemp(prefix="cwray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=temp, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def local_summary():
    return evaluate_checkpoint(REFERENCE_CHECKPOINT, SPEC)


def untimed(episodes: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if k not in TIMING} for e in episodes]


def assert_same_score(summary: dict, local: dict) -> None:
    assert untimed(summary["episodes"]) == untimed(local["episodes"])
    assert summary["per_offset"] == local["per_offset"] and summary["overall"] == local["overall"]
    assert summary["benchmark"] == local["benchmark"] and summary["submission"] == local["submission"]


class KillAfterFirstChunk:
    """A real backend whose worker is SIGKILLed once, right after the first chunk came back:
    with one worker, that process is then playing the job's next chunk. `events` lists, in
    order, every episode the backend reported ("episode", key) and every chunk it yielded
    ("chunk", unit)."""

    def __init__(self, backend: Backend) -> None:
        self.backend, self.name = backend, backend.name
        self.results: list[ChunkResult] = []
        self.events: list[tuple] = []

    def play(self, work: Work, units: Iterable[int], on_record=None) -> Generator[ChunkResult, None, None]:
        def heard(record: dict) -> None:
            self.events.append(("episode", episode_key(work.job, record)))
            if on_record is not None:
                on_record(record)

        for result in self.backend.play(work, units, on_record=heard):
            self.events.append(("chunk", result.unit))
            self.results.append(result)
            if len(self.results) == 1:
                os.kill(result.worker_pid, signal.SIGKILL)
            yield result

    def describe(self) -> dict:
        return self.backend.describe()

    def close(self) -> None:
        self.backend.close()


def test_a_job_on_ray_with_a_worker_killed_mid_job_scores_as_the_local_one(cluster, local_summary, tmp_path):
    backend = KillAfterFirstChunk(make_backend("ray", workers=1))
    summary = evaluate_checkpoint(REFERENCE_CHECKPOINT, SPEC, tmp_path, backend=backend, job="j-test")
    assert summary is not None
    assert_same_score(summary, local_summary)
    first, second = backend.results
    assert first.attempts == 1 and second.attempts == 2  # the killed worker's chunk was played again
    assert second.worker_pid != first.worker_pid  # by a fresh actor
    assert first.worker_pid != os.getpid()  # and not in this process
    with ResultStore(tmp_path / STORE_FILE) as store:  # each episode stored once
        keys = [("j-test", *key) for key in store.episode_keys("j-test")]
        assert store.db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == len(keys)
    assert len(keys) == len(SPEC.pairs()) * len(SPEC.seeds)
    assert summary["provenance"]["backend"]["name"] == "ray"
    # every episode was reported once, the retried chunk's too, each before its chunk came back
    heard = [key for kind, key in backend.events if kind == "episode"]
    assert sorted(heard) == sorted(keys)
    for result in backend.results:
        chunk_at = backend.events.index(("chunk", result.unit))
        assert all(backend.events.index(("episode", episode_key("j-test", r))) < chunk_at for r in result.records)


def test_progress_moves_one_episode_at_a_time_with_chunks_in_flight_on_two_workers(cluster, tmp_path):
    """Two chunks of two episodes played at once by two actors: progress counts every
    episode once, one at a time, and never more than one unsaved episode per chunk in flight
    (a chunk's last episode is counted once the chunk is saved)."""
    spec = EvaluationSpec(task=REFERENCE_TASK, offsets=(12,), pairs_per_offset=4, envs=2, threads=1)
    saved: list[int] = []
    done: list[int] = []
    stores: list[ResultStore] = []

    def progress(p) -> None:
        if p.last is None:  # the count the job starts from
            assert p.done == 0
            return
        done.append(p.done)
        if not stores:  # a second connection, as the server reads what a job process writes
            stores.append(ResultStore(tmp_path / STORE_FILE))
        saved.append(len(stores[0].episode_keys("j-two")))

    summary = evaluate_checkpoint(REFERENCE_CHECKPOINT, spec, tmp_path, backend=make_backend("ray", workers=2),
                                  job="j-two", on_progress=progress)
    stores[0].close()
    assert summary is not None and len(summary["episodes"]) == 4
    assert done == [1, 2, 3, 4]
    assert all(d - s <= 2 for d, s in zip(done, saved, strict=True))  # 2 chunks in flight, 1 unsaved each
    assert saved[-1] == 4


def test_chunks_that_keep_failing_fail_the_job_with_the_reason(cluster, tmp_path):
    backend = KillAfterFirstChunk(make_backend("ray", workers=1, retries=0))
    with pytest.raises(ChunkFailed, match="chunk 1 failed 1 times") as failure:
        evaluate_checkpoint(REFERENCE_CHECKPOINT, SPEC, tmp_path, backend=backend, job="j-fail")
    assert "Actor" in failure.value.reason  # Ray's word for the worker that died
    with ResultStore(tmp_path / STORE_FILE) as store:
        assert len(store.episode_keys("j-fail")) == 1  # the first chunk is kept
    assert not (tmp_path / "metrics_summary.json").exists()


def test_server_jobs_play_their_chunks_on_the_cluster(cluster, local_summary, tmp_path):
    """The job queue's own process for a job (`job_worker --backend ray`) connects to the
    cluster by address and plays the job's chunks there."""
    queue = JobQueue(tmp_path / "jobs", ResultStore.in_state_dir(tmp_path), backend="ray", ray_address=cluster)
    job = Job(id=queue.new_id(), name="on-ray", task=SPEC.task, spec=SPEC.to_dict(), checkpoint_sha256="", total=2)
    queue.folder(job.id).mkdir(parents=True)
    job.checkpoint_sha256 = pack_checkpoint(REFERENCE_CHECKPOINT, queue.folder(job.id) / "checkpoint.tar")
    queue.add(job)
    deadline = time.monotonic() + 900
    while job.state not in FINAL and time.monotonic() < deadline:
        queue.tick()
        time.sleep(0.5)
    queue.stop()
    assert job.state == DONE, f"{job.state}: {job.message}; log: {queue.log_tail(job.id)}"
    summary = json.loads((queue.folder(job.id) / "metrics_summary.json").read_text())
    assert_same_score(summary, {**local_summary, "submission": summary["submission"]})
    assert summary["provenance"]["backend"]["name"] == "ray"


def test_a_batch_plays_its_checkpoint_on_the_cluster_as_the_local_job_does(cluster, local_summary, tmp_path):
    """`cw-server batch --backend ray`: the checkpoint's units go to the cluster, the
    baselines play here (the one Backend type plays both), and the stored entry scores as
    the local evaluation does."""
    from cw_server.eval.batch import run_batch
    from cw_server.eval.batch_spec import BatchSpec, CheckpointEntry
    from cw_server.eval.store import ResultStore

    batch = BatchSpec(name="on-ray", tasks=(SPEC.task,), offsets=SPEC.offsets, pairs_per_offset=1, envs=1, threads=1,
                      baselines=("hold",), checkpoints=(CheckpointEntry(path=REFERENCE_CHECKPOINT, name="ref"),))
    backend = make_backend("ray", cluster, workers=1)
    out = io.StringIO()
    try:
        with ResultStore.in_state_dir(tmp_path) as store:
            run_batch(batch, store, backend=backend, out=out)
            rows = {row["name"]: row for row in store.entries()}
            summary = store.summary(rows["ref"]["job"])
    finally:
        backend.close()
    assert set(rows) == {"ref", "hold"} and rows["hold"]["episodes"] == 2 and summary is not None
    assert untimed(summary["episodes"]) == untimed(local_summary["episodes"])
    assert summary["per_offset"] == local_summary["per_offset"]
    # one progress line per episode played on Ray, in the local backend's format and count
    lines = out.getvalue().splitlines()
    progress = [line for line in lines if re.match(r"\s*\d+/4 episodes +\d+%", line)]
    assert [int(line.split("/")[0]) for line in progress] == [1, 2, 3, 4]
    printed = {tuple(map(int, m.groups()[:3])): m.group(4) == "solved"
               for line in progress if (m := re.search(r"ref insertion_usb offset (\d+) pair (\d+) seed (\d+): "
                                                        r"(solved|not solved)", line))}
    assert printed == {(e["offset"], e["pair"], e["seed"]): e["success"] for e in summary["episodes"]}
