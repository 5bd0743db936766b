"""A job whose process dies resumes while the server runs, from what the results store
holds, to the records of an uninterrupted run; cancel never blocks the loop.

The reference checkpoint (assets/reference/) is submitted as small jobs: one pair of
offset 12 per planner seed, so each chunk is one short episode.
"""
from __future__ import annotations

import os
import signal

import pytest

from tests.live_server import LiveServer
from tests.service.test_job_durability import (
    SERVER_ARGS,
    TINY,
    job_processes,
    played_once,
    submit,
    uninterrupted,
    untimed,
)
from tests.service.wire import Raw, counted, pid_alive, wait_job, wait_until

pytestmark = pytest.mark.timeout(300)

THREE_CHUNKS = {**TINY, "seeds": [0, 1, 2]}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("recovery"), *SERVER_ARGS, "--job-retries", "1") as live:
        yield live


def test_a_killed_job_process_resumes_from_its_last_chunk(server):
    with Raw(server.address) as raw:
        job = submit(raw, THREE_CHUNKS)
        wait_job(raw, job, until=lambda s: s["state"] == "running" and s["progress"]["done"] >= 1)
        (pid,) = job_processes(job)
        os.kill(pid, signal.SIGKILL)
        status = wait_job(raw, job)
        assert status["state"] == "done", status
        assert status["restarts"] == 1 and counted(status) == (3, 3)
        summary = raw.ok("job_result", {"job": job})["summary"]
    assert played_once(server.state_dir / "jobs" / job, 3), "each chunk played exactly once"
    assert untimed(summary["episodes"]) == untimed(uninterrupted(THREE_CHUNKS))  # as if never killed


def test_a_job_that_keeps_dying_fails_after_its_retries(server):
    with Raw(server.address) as raw:
        job = submit(raw, THREE_CHUNKS)
        for _attempt in range(2):  # the first run and its one retry
            wait_job(raw, job, until=lambda s: s["state"] == "running" and job_processes(job))
            (pid,) = job_processes(job)
            os.kill(pid, signal.SIGKILL)
            wait_until(lambda pid=pid: not pid_alive(pid), 10, "the killed job process to be gone")
        status = wait_job(raw, job)
        assert status["state"] == "failed" and status["restarts"] == 1, status
        assert "status -9" in status["message"]


def test_cancel_answers_at_once_although_the_process_does_not_stop(server):
    with Raw(server.address) as raw:
        job = submit(raw, THREE_CHUNKS)
        wait_job(raw, job, until=lambda s: s["state"] == "running" and job_processes(job))
        (pid,) = job_processes(job)
        os.kill(pid, signal.SIGSTOP)  # a stopped process does not act on SIGTERM
        assert raw.ok("cancel", {"job": job}) == {"job": job, "state": "cancelled"}
        assert raw.ok("ping")["time"] > 0
        # Answered while the stopped process still exists (it ignores SIGTERM and is killed
        # only 10 s later): the loop did not wait for it.
        assert pid_alive(pid), "cancel was answered only after the job process ended"
        assert raw.ok("job_status", {"job": job})["state"] == "cancelled"
        wait_until(lambda: not pid_alive(pid), 30, "the stopped job process to be killed")
        assert raw.ok("job_status", {"job": job})["state"] == "cancelled"
