"""A run's folder: one reader and writer per file, so a torn or missing file reads the same
way for the queue, the job process and a session, and a failed write keeps the old file."""
from __future__ import annotations

import fcntl
import json
import os

import pytest

from cw_client.shared.vocabulary import SubmissionKind
from cw_server.eval.job_folder import PROGRESS_FILE, JobFolder
from cw_server.eval.progress import Progress
from cw_server.eval.store import ResultStore
from cw_server.service.access import Caller
from cw_server.service.jobs import Job, JobQueue


def test_progress_is_written_in_one_shape_and_a_stream_run_has_no_eta(tmp_path):
    folder = JobFolder(tmp_path)
    folder.write_progress(Progress(done=2, total=5, eta_s=1.5, last={"pair": 1}))
    assert json.loads((tmp_path / PROGRESS_FILE).read_text()) == {"done": 2, "total": 5, "eta_s": 1.5}
    folder.write_progress(Progress(done=3, total=5), timed=False)  # a client paces a stream run: no ETA
    assert folder.read_progress(5) == {"done": 3, "total": 5}


@pytest.mark.parametrize("content", [None, "", '{"done": 3, "tot', "[3, 5]", "null"])
def test_a_missing_torn_or_foreign_progress_file_reads_as_nothing_done(tmp_path, content):
    if content is not None:
        (tmp_path / PROGRESS_FILE).write_text(content)
    assert JobFolder(tmp_path).read_progress(7) == {"done": 0, "total": 7}


def test_a_failed_progress_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    folder = JobFolder(tmp_path)
    folder.write_progress(Progress(done=1, total=4))

    def broken(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        folder.write_progress(Progress(done=2, total=4))
    monkeypatch.undo()
    assert folder.read_progress(4) == {"done": 1, "total": 4, "eta_s": None}
    assert [p.name for p in tmp_path.iterdir()] == [PROGRESS_FILE]


def test_resuming_cuts_a_torn_episode_row_so_the_next_append_is_whole(tmp_path):
    folder = JobFolder(tmp_path / "run")
    folder.path.mkdir()
    assert folder.resume_episodes() == [] and folder.read_spec() is None
    folder.append_episodes([{"unit": 0, "record": {"pair": 0}}])
    with open(folder.episodes_file, "a") as f:
        f.write('{"unit": 1, "rec')  # killed mid-write
    assert folder.resume_episodes() == [{"unit": 0, "record": {"pair": 0}}]
    folder.append_episodes([{"unit": 1, "record": {"pair": 1}}])
    assert [row["unit"] for row in folder.resume_episodes()] == [0, 1]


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


def test_the_queue_reads_job_records_and_progress_through_the_folder(tmp_path):
    alice = Caller("alice", False, b"a")
    with ResultStore(tmp_path / "results.sqlite") as store:
        queue = JobQueue(tmp_path / "jobs", store)
        job = Job(id="j-1", name="run", task="insertion_usb", spec={}, checkpoint_sha256=None, total=3,
                  owner="alice", kind=SubmissionKind.STREAM)
        queue.add(job)
        folder = queue.job_folder(job.id)
        assert folder.path == queue.folder(job.id) and folder.read_job()["id"] == "j-1"
        assert queue.status(job.id, alice)["progress"] == {"done": 0, "total": 3}
        folder.progress_file.write_text('{"done": 2')  # torn: the status still answers
        assert queue.status(job.id, alice)["progress"] == {"done": 0, "total": 3}
        folder.write_progress(Progress(done=2, total=3), timed=False)
        assert queue.status(job.id, alice)["progress"] == {"done": 2, "total": 3}
        (tmp_path / "jobs" / "j-torn").mkdir()
        (tmp_path / "jobs" / "j-torn" / "job.json").write_text('{"id": "j-to')  # a crash before the first record
        assert set(JobQueue(tmp_path / "jobs", store).jobs) == {"j-1"}
