"""Everybody gets the same metrics: a checkpoint scored twice through the server scores
identically, as it does played locally or as a batch's job (one pipeline), and an
action-stream run of the same pairs is scored by the same code into a record of the same
shape."""
from __future__ import annotations

import io

import numpy as np
import pytest

from cw_client.jobs import play_benchmark, submit_checkpoint, wait
from cw_client.shared.metrics import summarise_episodes
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK
from cw_server.service.config import ServerConfig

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


def test_a_server_job_a_local_evaluation_and_a_batch_job_end_with_the_same_records(job_summaries, tmp_path):
    """One pipeline (cw_server/eval/driver.py) plays all three: the server's job in its own
    process into the server's store, `cw-server evaluate`'s function into a folder's store,
    and a batch's job of the same checkpoint and spec into a batch store. Their records,
    metrics and summary blocks agree; only the submission's name and the times differ."""
    from cw_server.eval.batch import run_batch
    from cw_server.eval.batch_spec import BatchSpec, CheckpointEntry
    from cw_server.eval.evaluation import evaluate_checkpoint
    from cw_server.eval.spec import EvaluationSpec
    from cw_server.eval.store import ResultStore

    served = job_summaries[0]
    threads = ServerConfig().job_threads  # what the live server's jobs plan with
    spec = EvaluationSpec(task=REFERENCE_TASK, offsets=tuple(SLICE["offsets"]),
                          pairs_per_offset=SLICE["pairs_per_offset"], threads=threads, name="first")
    local = evaluate_checkpoint(REFERENCE_CHECKPOINT, spec, tmp_path / "evaluate")
    batch = BatchSpec(name="parity", tasks=(REFERENCE_TASK,), offsets=spec.offsets,
                      pairs_per_offset=spec.pairs_per_offset, envs=spec.envs, threads=threads,
                      checkpoints=(CheckpointEntry(path=REFERENCE_CHECKPOINT, name="first"),))
    with ResultStore(tmp_path / "batch.sqlite") as store:
        run_batch(batch, store, out=io.StringIO())
        (row,) = store.entries()
        batched = store.summary(row["job"])
    assert local is not None and batched is not None
    for summary in (local, batched):
        assert untimed(summary["episodes"]) == untimed(served["episodes"])
        for block in ("per_offset", "overall", "per_seed", "seeds", "benchmark", "planner", "format"):
            assert summary[block] == served[block], block
        assert summary["submission"] == served["submission"]  # the same bytes: the uploaded archive is canonical
        assert set(summary["provenance"]) == set(served["provenance"])
        assert summary["provenance"]["backend"] == served["provenance"]["backend"] == {"name": "local"}
