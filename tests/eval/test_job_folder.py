"""A run's folder: one reader and writer per file, so a torn or missing file reads the same
way for the queue, the job process and a session; a run's progress is in the results store."""
from __future__ import annotations

import fcntl

import pytest

from cw_client.shared.vocabulary import SubmissionKind
from cw_server.eval.job_folder import JobFolder
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.service.access import Caller
from cw_server.service.jobs import Job, JobQueue


def test_the_log_tail_skips_blank_lines_and_a_missing_log_is_empty(tmp_path):
    folder = JobFolder(tmp_path)
    assert folder.log_tail(2) == []
    folder.log_file.write_text("one\n\n  \ntwo\nthree\n")
    assert folder.log_tail(2) == ["two", "three"]


def test_the_log_tail_is_plain_text_without_ray_s_colour_codes(tmp_path):
    """What Ray writes to a job's log when it connects to a cluster with a dashboard (its
    own line, byte for byte), a coloured prefix and a terminal title: `cw status` shows
    the words, never the escape codes."""
    folder = JobFolder(tmp_path)
    folder.log_file.write_bytes(
        b"2026-12-21 23:58:11,812\tINFO worker.py:2025 -- Connected to Ray cluster. View the dashboard at "
        b"\x1b[1m\x1b[32m127.0.0.1:8265 \x1b[39m\x1b[22m\n"
        b"\x1b[36m(ChunkActor pid=4242)\x1b[0m loaded\n"
        b"\x1b]0;title\x07progress\r1/2 episodes\n")
    assert folder.log_tail(5) == [
        "2026-12-21 23:58:11,812\tINFO worker.py:2025 -- Connected to Ray cluster. View the dashboard at "
        "127.0.0.1:8265 ",
        "(ChunkActor pid=4242) loaded", "progress", "1/2 episodes"]


def test_the_lock_keeps_a_second_writer_out_until_it_is_released(tmp_path):
    folder = JobFolder(tmp_path)
    with folder.lock():
        with open(tmp_path / ".lock") as other, pytest.raises(BlockingIOError):
            fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    with open(tmp_path / ".lock") as other:
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_the_queue_reads_job_records_through_the_folder_and_progress_from_the_store(tmp_path):
    alice = Caller("alice", False, b"a")
    with ResultStore(tmp_path / "results.sqlite") as store:
        queue = JobQueue(tmp_path / "jobs", store)
        job = Job(id="j-1", name="run", task="insertion_usb", spec={}, checkpoint_sha256=None, total=3,
                  owner="alice", kind=SubmissionKind.STREAM)
        queue.add(job)
        folder = queue.job_folder(job.id)
        assert folder.path == queue.folder(job.id) and folder.read_job()["id"] == "j-1"
        assert queue.status(job.id, alice)["progress"] == {"done": 0, "total": 3}  # not started: nothing stored
        record = JobRecord(id="j-1", task="insertion_usb", benchmark_version="v", offsets=(12,),
                           pairs={"12": [0, 1, 2]}, seeds=(0,), full=False)
        store.open_job(record, Submission(kind=SubmissionKind.STREAM, name="run"), created="t")
        store.set_progress("j-1", {"done": 2, "total": 3})  # as a stream run's session writes it: no ETA
        assert queue.status(job.id, alice)["progress"] == {"done": 2, "total": 3}
        store.set_progress("j-1", {"done": 3, "total": 3, "eta_s": 0.0})
        assert queue.status(job.id, alice)["progress"] == {"done": 3, "total": 3, "eta_s": 0.0}
        (tmp_path / "jobs" / "j-torn").mkdir()
        (tmp_path / "jobs" / "j-torn" / "job.json").write_text('{"id": "j-to')  # a crash before the first record
        assert set(JobQueue(tmp_path / "jobs", store).jobs) == {"j-1"}
