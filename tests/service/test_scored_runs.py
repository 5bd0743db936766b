"""Server-recorded action-stream runs over real sockets: the server fixes the pairs, refuses
a reset that would erase a stepped episode, hides errors and success until an episode is
over, and stores the run as a job whose metrics follow from its records. Session workers
never load torch."""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from cw_client.client import Client
from cw_client.jobs import play_scored
from cw_client.shared.errors import FailedPrecondition, InvalidArgument
from cw_server.data.pairs import load_pairs
from cw_server.eval.store import ResultStore
from cw_server.paths import REFERENCE_TASK as TASK
from cw_server.service.config import ServerConfig

MODALITIES = ["pointcloud"]
HIDDEN = {"errors", "success", "truncated", "sim_fault"}


@pytest.fixture(scope="module")
def client(live_server):
    with Client(live_server.address, timeout_s=60.0) as client:
        yield client


def replay_policy():
    """Plays each pair's held-out actions: an independent truth, they reach every goal."""
    pairs = load_pairs(TASK)

    def policy(obs: dict, info: dict) -> np.ndarray:
        pair = pairs.with_offset(info["offset"])[info["pair"]]
        return pair.actions[min(info["t"], pair.offset - 1)]

    return policy


def zero_policy(obs: dict, info: dict) -> np.ndarray:
    return np.zeros(6, np.float32)


def test_reset_is_refused_once_an_episode_is_stepped(client):
    run = client.run_begin(TASK, MODALITIES, "reset-probe", offsets=[12], pairs_per_offset=2)
    session = run["session"]
    try:
        first = client.reset(session)
        again = client.reset(session)  # before the first step a reset only restores the same pair again
        assert (first["episode"], first["offset"], first["pair"]) == (again["episode"], again["offset"],
                                                                      again["pair"]) == (0, 12, 0)
        np.testing.assert_array_equal(first["obs"]["pointcloud"], again["obs"]["pointcloud"])
        client.step(session, np.zeros(6))
        with pytest.raises(FailedPrecondition, match="cannot be reset"):
            client.reset(session)
        assert client.ping(session)["session"]["t"] == 1  # the refused reset changed nothing
        assert client.step(session, np.zeros(6))["t"] == 2
    finally:
        client.close_session(session)
    status = client.job_status(run["job"])
    assert status["state"] == "cancelled" and "before its last episode" in status["message"]
    assert run["job"] not in {row["job"] for row in client.results()["results"]}


def test_a_run_needs_its_name_and_modalities(client):
    with pytest.raises(InvalidArgument, match="name"):
        client.call("run_begin", {"task": TASK, "modalities": MODALITIES})
    with pytest.raises(InvalidArgument, match="modalities"):
        client.call("run_begin", {"task": TASK, "name": "x"})
    with pytest.raises(InvalidArgument, match="pairs_per_offset"):
        client.run_begin(TASK, MODALITIES, "x", pairs_per_offset=0)


@pytest.fixture(scope="module")
def zero_run(client):
    """A scored zero-action run, every step reply kept."""
    run = client.run_begin(TASK, MODALITIES, "zero", offsets=[12, 24], pairs_per_offset=2)
    session, replies = run["session"], []
    for _ in range(run["episodes"]):
        replies.append([client.reset(session)])
        while "done" not in replies[-1][-1] or not replies[-1][-1]["done"]:
            replies[-1].append(client.step(session, np.zeros(6)))
    with pytest.raises(FailedPrecondition, match="the run is over"):
        client.reset(session)
    closed = client.close_session(session)
    return run, replies, closed


def test_the_server_fixes_the_pairs_and_hides_feedback_until_an_episode_ends(zero_run):
    run, replies, closed = zero_run
    assert run["episodes"] == 4 and run["split"] == "dev"
    assert [(e[0]["offset"], e[0]["pair"]) for e in replies] == [(12, 0), (12, 1), (24, 0), (24, 1)]
    for episode in replies:
        *running, last = episode[1:]
        for step in running:
            assert not step["done"] and not HIDDEN & set(step), step.keys()
        assert last["done"] and HIDDEN <= set(last)
    assert closed["finished"] and closed["episodes_played"] == 4


def test_the_stored_run_is_a_job_whose_metrics_follow_from_its_records(client, live_server, zero_run):
    run, replies, _ = zero_run
    summary = client.job_result(run["job"])["summary"]
    records = summary["episodes"]
    assert summary["submission"]["kind"] == "stream" and summary["benchmark"]["split"] == "dev"
    assert summary["benchmark"]["version"] == client.hello()["benchmark"] == summary["provenance"]["benchmark_version"]
    # the records are what the steps said at the end of each episode
    assert [(r["offset"], r["pair"], r["steps"], r["success"]) for r in records] == [
        (e[0]["offset"], e[0]["pair"], e[-1]["t"], e[-1]["success"]) for e in replies]
    assert all(r["actions"] == [[0.0] * 6] * r["steps"] for r in records)
    # success per offset and overall, counted by hand from the records
    for offset in ("12", "24"):
        mine = [r for r in records if str(r["offset"]) == offset]
        assert summary["per_offset"][offset]["success_rate"]["mean"] == sum(r["success"] for r in mine) / len(mine)
    rates = [summary["per_offset"][o]["success_rate"]["mean"] for o in ("12", "24")]
    assert summary["overall"]["success_rate"]["mean"] == pytest.approx(np.mean(rates))
    # the results store holds the same records and progress, the job folder the same summary,
    # and `results` lists it beside checkpoint jobs
    with ResultStore.in_state_dir(live_server.state_dir) as store:
        assert store.episodes(run["job"]) == records
        assert store.progress(run["job"]) == {"done": 4, "total": 4}  # a client paces the run: no ETA
    folder = Path(live_server.state_dir) / "jobs" / run["job"]
    assert json.loads((folder / "metrics_summary.json").read_text()) == summary
    assert client.job_status(run["job"])["progress"] == {"done": 4, "total": 4}
    row = next(r for r in client.results()["results"] if r["job"] == run["job"])
    assert (row["kind"], row["split"], row["success_rate"]) == ("stream", "dev", summary["overall"]["success_rate"]
                                                                ["mean"])


def test_replaying_the_held_out_actions_solves_every_pair_of_a_scored_run(client):
    finished = []
    summary = play_scored(client, TASK, replay_policy(), name="replay", modalities=MODALITIES, offsets=[12],
                          pairs_per_offset=3, on_episode=finished.append)
    assert [e["success"] for e in finished] == [True] * 3
    assert summary["overall"]["success_rate"]["mean"] == 1.0 and summary["per_offset"]["12"]["pairs"] == 3
    assert client.job_status(summary["submission"]["job"])["state"] == "done"


def test_practice_sessions_keep_full_feedback_and_store_nothing(client):
    before = {row["job"] for row in client.results()["results"]}
    opened = client.open_session(TASK, 12, 0, modalities=MODALITIES, seed=3)
    session = opened["session"]
    try:
        client.reset(session)
        step = client.step(session, np.zeros(6))
        assert HIDDEN <= set(step)
        client.step(session, np.zeros(6))
        client.reset(session)  # practice may always start over
    finally:
        record = client.close_session(session)["record"]
    assert record["seed"] == 3 and record["steps"] == 0
    assert {row["job"] for row in client.results()["results"]} == before


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def _maps_torch(pid: int) -> bool:
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_session_workers_never_load_torch(client, live_server):
    sessions = [client.open_session(TASK, 12, i, modalities=MODALITIES)["session"] for i in range(2)]
    runs = [client.run_begin(TASK, MODALITIES, "torch-probe", offsets=[12], pairs_per_offset=1)["session"]]
    try:
        for session in sessions + runs:
            client.reset(session)
            client.step(session, np.zeros(6))
        children = _children(live_server.process.pid)
        loaded = Counter(_maps_torch(pid) for pid in children)
        # the three stepped sessions each have a worker; only the checkpoint validators may load torch
        assert loaded[False] >= 3 and loaded[True] <= ServerConfig().validators, loaded
    finally:
        for session in sessions + runs:
            client.close_session(session)
