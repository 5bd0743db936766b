"""Everybody gets the same metrics: a checkpoint scored twice through the server scores
identically, and an action-stream run of the same pairs is scored by the same code into a
record of the same shape."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.jobs import play_benchmark, submit_checkpoint, wait
from cw_client.shared.metrics import summarise_episodes
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK

SLICE = {"pairs_per_offset": 2, "offsets": [12]}
TIMING = {"plan_ms_median"}



@pytest.fixture(scope="module")
def job_summaries(client):
    summaries = []
    for name in ("first", "second"):
        job = submit_checkpoint(client, REFERENCE_CHECKPOINT, REFERENCE_TASK, name=name, **SLICE)
        summaries.append(wait(client, job, poll_s=0.2, timeout_s=300))
    return summaries


def untimed(episodes: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if k not in TIMING} for e in episodes]


def test_the_same_submission_and_seed_score_identically(job_summaries):
    first, second = job_summaries
    assert untimed(first["episodes"]) == untimed(second["episodes"])
    assert first["per_offset"] == second["per_offset"] and first["overall"] == second["overall"]
    assert first["provenance"]["checkpoint_sha256"] == second["provenance"]["checkpoint_sha256"]
    assert first["submission"]["name"] != second["submission"]["name"]


def test_an_action_stream_is_scored_by_the_same_code_into_the_same_record(client, job_summaries):
    planned = job_summaries[0]
    streamed = play_benchmark(client, REFERENCE_TASK, lambda obs, info: np.zeros(6, np.float32), name="zero", **SLICE)
    assert set(streamed) == set(planned) - {"planner"}
    assert [set(e) for e in streamed["episodes"]] == [set(e) for e in planned["episodes"]]
    assert ([(e["offset"], e["pair"]) for e in streamed["episodes"]]
            == [(e["offset"], e["pair"]) for e in planned["episodes"]])
    assert set(streamed["per_offset"]["12"]) == set(planned["per_offset"]["12"])
    assert streamed["submission"]["kind"] == "stream" and streamed["provenance"]["checkpoint_sha256"] is None
    # the planner acts, the zero stream does not: their records and metrics differ
    assert untimed(streamed["episodes"]) != untimed(planned["episodes"])
    assert all(e["planning_cost"] is None for e in streamed["episodes"])
    # and the summary is exactly the standard function of its records
    again = summarise_episodes(streamed["episodes"], submission=streamed["submission"], benchmark=streamed["benchmark"])
    assert again["per_offset"] == streamed["per_offset"] and again["overall"] == streamed["overall"]


PLANNER_ONLY = {"planning_cost", "plan_ms_median"}


def _replayed(client, record: dict, *, scored: bool) -> dict:
    """`record`'s actions played again through a practice session or a one-pair scored run."""
    if scored:
        run = client.run_begin(REFERENCE_TASK, ["pointcloud"], "parity", offsets=[record["offset"]],
                               pairs_per_offset=record["pair"] + 1)
        session, skip = run["session"], record["pair"]
    else:
        session = client.open_session(REFERENCE_TASK, record["offset"], record["pair"], seed=record["seed"])["session"]
        skip = 0
    try:
        for _ in range(skip):  # earlier pairs of the run: played out with zeros
            client.reset(session)
            while not client.step(session, np.zeros(6))["done"]:
                pass
        client.reset(session)
        for action in record["actions"]:
            client.step(session, np.asarray(action, np.float32))
    finally:
        closed = client.close_session(session)
    return closed["record"]


@pytest.mark.parametrize("scored", [False, True], ids=["practice", "scored-run"])
def test_a_jobs_actions_replayed_through_a_session_give_the_same_record(client, job_summaries, scored):
    planned = job_summaries[0]["episodes"][1]
    replayed = _replayed(client, planned, scored=scored)
    assert {k: v for k, v in replayed.items() if k not in PLANNER_ONLY} == {
        k: v for k, v in planned.items() if k not in PLANNER_ONLY}
    assert planned["planning_cost"] is not None and replayed["planning_cost"] is None
