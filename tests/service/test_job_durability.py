"""No finished result is lost: jobs and results across graceful and hard server restarts.

One state directory, several servers in turn (the tests run in file order and hand the
directory on). The reference checkpoint (assets/reference/) is submitted as a tiny job:
one pair of offset 12 (budget 15), so an evaluation takes seconds.
"""
from __future__ import annotations

import json
import os
import signal

import pytest

from cw_server.eval.store import ResultStore
from tests.live_server import LiveServer
from tests.service.wire import (
    TASK,
    Raw,
    cmdline,
    counted,
    descendants,
    expect_error,
    pid_alive,
    reference_tar,
    upload,
    wait_job,
    wait_until,
)

pytestmark = pytest.mark.timeout(300)

SERVER_ARGS = ("--spare-workers", "0", "--job-threads", "1")
TINY = {"task": TASK, "pairs_per_offset": 1, "offsets": [12]}
TWO_CHUNKS = {**TINY, "seeds": [0, 1]}  # two planner seeds: two chunks of one episode each
TIMING = {"plan_ms_median"}


def untimed(episodes: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if k not in TIMING} for e in episodes]


def uninterrupted(body: dict) -> list[dict]:
    """The episode records of the job BODY asks for (at the server's --job-threads 1), played
    here in one go by the same pipeline: what a killed and resumed job must end with."""
    from cw_server.eval.evaluation import evaluate_checkpoint
    from cw_server.eval.spec import EvaluationSpec
    from cw_server.paths import REFERENCE_CHECKPOINT

    spec = EvaluationSpec(task=body["task"], offsets=tuple(body["offsets"]), pairs_per_offset=body["pairs_per_offset"],
                          seeds=tuple(body.get("seeds", (0,))), threads=1)
    summary = evaluate_checkpoint(REFERENCE_CHECKPOINT, spec)
    assert summary is not None
    return summary["episodes"]


def played_once(folder, total: int) -> bool:
    """No episode count the job's processes printed (log.txt, a line per finished episode)
    appears twice, and the last is the total: a resumed process went on from what the store
    held and played nothing again (one that started over would count 1/TOTAL again)."""
    counts = [line for line in (folder / "log.txt").read_text().splitlines() if line.endswith(f"/{total} episodes")]
    return len(counts) == len(set(counts)) and counts[-1:] == [f"{total}/{total} episodes"]


@pytest.fixture(scope="module")
def state(tmp_path_factory):
    """What the tests of this module hand on: the state directory and the job ids."""
    return {"dir": tmp_path_factory.mktemp("durable")}


def start(state) -> LiveServer:
    server = LiveServer(state["dir"], *SERVER_ARGS).start()
    state["server"] = server
    return server


def submit(raw: Raw, spec: dict) -> str:
    reply = raw.ok("submit", {"upload": upload(raw, reference_tar()), **spec}, timeout_ms=120_000)
    assert reply["state"] == "queued" and reply["job"].startswith("j-")
    return reply["job"]


def job_processes(job: str) -> list[int]:
    return [int(p) for p in os.listdir("/proc") if p.isdigit() and "job_worker" in cmdline(int(p))
            and job in cmdline(int(p))]


@pytest.fixture(autouse=True, scope="module")
def stop_last_server(state):
    yield
    server = state.get("server")
    if server is not None:
        server.stop()
    for job in state.get("orphans", []):  # job processes this module's servers left running
        for pid in job_processes(job):
            os.kill(pid, signal.SIGKILL)


def test_a_finished_result_survives_a_graceful_restart(state):
    server = start(state)
    with Raw(server.address) as raw:
        job = submit(raw, TINY)
        status = wait_job(raw, job)
        assert status["state"] == "done", status
        assert counted(status) == (1, 1) and status["progress"]["eta_s"] == 0.0
        results = raw.ok("results")
        summary = raw.ok("job_result", {"job": job})["summary"]
    assert [r["job"] for r in results["results"]] == [job]
    assert summary["format"] == "contactworld-metrics/1"
    assert summary["submission"]["kind"] == "checkpoint"
    assert summary["benchmark"]["task"] == TASK and summary["benchmark"]["offsets"] == [12]
    assert len(summary["episodes"]) == 1 and summary["episodes"][0]["offset"] == 12
    assert results["results"][0]["success_rate"] == summary["overall"]["success_rate"]["mean"]
    assert server.stop() == 0
    server = start(state)  # same state directory
    with Raw(server.address) as raw:
        assert raw.ok("results") == results
        assert raw.ok("job_result", {"job": job})["summary"] == summary
        after = raw.ok("job_status", {"job": job})
    assert {k: after[k] for k in ("state", "progress", "submitted", "started", "finished")} == \
        {k: status[k] for k in ("state", "progress", "submitted", "started", "finished")}
    state["first"], state["results"], state["summary"] = job, results, summary


def test_a_job_killed_with_the_server_resumes_after_restart(state):
    server = state["server"]
    with Raw(server.address) as raw:
        job = submit(raw, TWO_CHUNKS)
        expect_error(raw.call("job_result", {"job": job}), "FAILED_PRECONDITION")  # not finished
        running = wait_job(raw, job, until=lambda s: s["state"] == "running" and s["progress"]["done"] >= 1)
    assert counted(running) == (1, 2), running
    # a hard crash: the server and its job process die at once, no shutdown code runs
    tree = [server.process.pid] + descendants(server.process.pid)
    for pid in tree:
        os.kill(pid, signal.SIGKILL)
    server.process.wait(10)
    wait_until(lambda: not any(pid_alive(p) for p in tree), 10, "the killed processes to be gone")
    folder = state["dir"] / "jobs" / job
    assert json.loads((folder / "job.json").read_text())["state"] == "running"
    with ResultStore.in_state_dir(state["dir"]) as store:  # the first chunk is in the store, the summary is not
        assert store.episode_keys(job) == {(12, 0, 0)} and not store.has_summary(job)
    assert not (folder / "metrics_summary.json").exists()

    server = start(state)
    with Raw(server.address) as raw:
        status = wait_job(raw, job)
        assert status["state"] == "done", status
        assert counted(status) == (2, 2)
        summary = raw.ok("job_result", {"job": job})["summary"]
        results = raw.ok("results")["results"]
        assert raw.ok("job_result", {"job": state["first"]})["summary"] == state["summary"]
    assert played_once(folder, 2), "resumed, each chunk played exactly once"
    assert untimed(summary["episodes"]) == untimed(uninterrupted(TWO_CHUNKS))  # as if never killed
    assert json.loads((folder / "metrics_summary.json").read_text()) == summary  # written from the store
    assert len(summary["episodes"]) == 2 and [s["seed"] for s in summary["per_seed"]] == [0, 1]
    assert summary["seeds"] == [0, 1]
    assert [r["job"] for r in results] == [state["first"], job]  # oldest first, nothing lost
    with ResultStore.in_state_dir(state["dir"]) as store:  # the one store of results holds each episode once
        assert sorted(store.episode_keys(job)) == [(12, 0, 0), (12, 0, 1)]
        assert store.summary(job) == summary


def test_a_server_killed_hard_leaves_no_job_process_behind(state):
    server = state["server"]
    with Raw(server.address) as raw:
        job = submit(raw, TWO_CHUNKS)
        wait_job(raw, job, until=lambda s: s["state"] == "running")
    state.setdefault("orphans", []).append(job)
    assert job_processes(job), "the job runs in its own process"
    server.process.send_signal(signal.SIGKILL)
    server.process.wait(10)
    wait_until(lambda: job_processes(job) == [], 30, "the evaluation process to end with its server")
