"""The ways to be scored: submit a checkpoint as a server job, or stream actions.

A checkpoint job runs entirely on the server (it plans with the submitted world model). A
scored action-stream run (`play_scored`) is recorded by the server: it fixes the pairs,
hides the errors until each episode is over, computes the metrics with the same code as a
checkpoint job and stores the run as a job (kind "stream") that `results` lists beside
checkpoint jobs. `play_benchmark` plays practice sessions and scores their records here,
with the same `cw_client.shared.metrics` function: for development, never for a leaderboard. Its
summary's kind is "stream" too (cw_client.shared.vocabulary), so whatever reads a summary knows
it; the `policy` it names, and no `job`, tell a practice run from a recorded one.
"""
from __future__ import annotations

import hashlib
import platform
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

import cw_client
from cw_client.client import Client
from cw_client.replies import BenchmarkInfoReply, JobStatusReply
from cw_client.shared.checkpoint_archive import upload_bytes
from cw_client.shared.errors import Cancelled, DeadlineExceeded, InvalidArgument, NotFound
from cw_client.shared.metrics import summarise_episodes
from cw_client.shared.vocabulary import SubmissionKind

Policy = Callable[[dict, dict], Any]


class JobFailed(Exception):
    """A checkpoint job ended in state `failed`; carries the server's message and log tail.

    Not a ProtocolError: every request succeeded, it is the job's work that failed."""

    code = "JOB_FAILED"

    def __init__(self, status: JobStatusReply) -> None:
        self.job = status.get("job")
        self.message = status.get("message") or "no message"
        self.log_tail = list(status.get("log_tail") or [])
        super().__init__("\n".join([f"job {self.job} failed: {self.message}", *self.log_tail]))


# --- checkpoint jobs -------------------------------------------------------------------


def upload(client: Client, data: bytes) -> str:
    """Upload DATA in chunks of the size the server asks for; returns the upload id."""
    began = client.upload_begin(len(data), hashlib.sha256(data).hexdigest())
    upload_id, chunk_bytes = began["upload"], int(began["chunk_bytes"])
    for offset in range(0, len(data), chunk_bytes):
        client.upload_chunk(upload_id, offset, data[offset:offset + chunk_bytes])
    return upload_id


def submit_checkpoint(client: Client, path: str | Path, task: str, *, pairs_per_offset: int | None = None,
                      offsets: list[int] | None = None, seeds: list[int] | None = None, name: str | None = None,
                      rollout_precision: str | None = None) -> str:
    """Upload the checkpoint at PATH and queue its evaluation on TASK; returns the job id."""
    upload_id = upload(client, upload_bytes(path))
    return client.submit(upload_id, task, pairs_per_offset=pairs_per_offset, offsets=offsets, seeds=seeds,
                         name=name, rollout_precision=rollout_precision)["job"]


def wait(client: Client, job: str, *, poll_s: float = 1.0, on_progress: Callable[[JobStatusReply], None] | None = None,
         timeout_s: float | None = None) -> dict:
    """Poll JOB until it ends and return its metrics summary. `on_progress` gets the status
    whenever its state or progress changed. Raises JobFailed (with the log tail), Cancelled,
    or DeadlineExceeded when `timeout_s` passed first."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    last = None
    while True:
        status = client.job_status(job)
        seen = (status["state"], status["progress"]["done"], status["progress"]["total"])
        if on_progress is not None and seen != last:
            on_progress(status)
        last = seen
        if status["state"] == "done":
            return client.job_result(job)["summary"]
        if status["state"] == "failed":
            raise JobFailed(status)
        if status["state"] == "cancelled":
            raise Cancelled(f"job {job} was cancelled" + (f": {status['message']}" if status.get("message") else ""))
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeadlineExceeded(f"job {job} still {status['state']} after {timeout_s:g} s")
            time.sleep(min(poll_s, remaining))
        else:
            time.sleep(poll_s)


# --- action streams ----------------------------------------------------------------------


def benchmark_pairs(info: BenchmarkInfoReply, task: str, offsets: list[int] | None,
                    pairs_per_offset: int | None) -> dict[int, list[int]]:
    """offset -> pair indices to play: the first `pairs_per_offset` of each offset (all by
    default), as a checkpoint job selects them."""
    if task not in info["tasks"]:
        raise NotFound(f"unknown task {task!r}; known: {sorted(info['tasks'])}")
    available = {int(entry["offset"]): int(entry["pairs"]) for entry in info["tasks"][task]}
    chosen = sorted(available) if offsets is None else [int(o) for o in offsets]
    unknown = [o for o in chosen if o not in available]
    if unknown:
        raise InvalidArgument(f"task {task!r} has no offsets {unknown}; it has {sorted(available)}")
    if pairs_per_offset is not None and pairs_per_offset < 1:
        raise InvalidArgument(f"pairs_per_offset must be >= 1; got {pairs_per_offset}")
    return {o: list(range(available[o] if pairs_per_offset is None else min(pairs_per_offset, available[o])))
            for o in chosen}


def play_episode(client: Client, task: str, offset: int, pair: int, policy: Policy, *,
                 seed: int = 0, modalities: list[str] | None = None) -> dict:
    """Run POLICY on one pair until the episode is done; returns the server's record.

    The policy sees (obs, info) with info holding `goal_obs`, `budget` and, after the first
    step, the last step's `t`, `errors` and `success`."""
    from cw_client.remote_env import RemoteEnv  # imports gymnasium where installed: not at `cw`'s start-up

    with RemoteEnv(client, task, offset, pair, modalities=modalities, seed=seed) as env:
        obs, info = env.reset()
        done = False
        while not done:
            obs, _reward, terminated, truncated, step_info = env.step(policy(obs, info))
            info = {**info, **step_info}
            done = terminated or truncated
    assert env.record is not None, "a session that was reset always has a record"
    return env.record


def play_scored(client: Client, task: str, policy: Policy, *, name: str, modalities: list[str],
                offsets: list[int] | None = None, pairs_per_offset: int | None = None,
                on_episode: Callable[[dict], None] | None = None) -> dict:
    """Play a server-recorded run of TASK with POLICY and return the stored run's metrics
    summary (its job is `summary["submission"]["job"]`).

    The policy sees (obs, info) with info holding `goal_obs`, `budget`, `t`, `episode`,
    `offset` and `pair`; no errors or success (the server reveals them when an episode
    ends). `on_episode` gets each episode's last step: offset, pair, steps, success,
    final_errors."""
    run = client.run_begin(task, modalities, name, offsets=offsets, pairs_per_offset=pairs_per_offset)
    session = run["session"]
    try:
        for _ in range(run["episodes"]):
            reset = client.reset(session)
            obs = reset["obs"]
            info: dict[str, Any] = {key: reset[key] for key in ("goal_obs", "budget", "t", "episode", "offset", "pair")}
            done = False
            while not done:
                step = client.step(session, policy(obs, info))
                obs, info, done = step["obs"], {**info, "t": step["t"]}, step["done"]
            if on_episode is not None:
                on_episode({"offset": info["offset"], "pair": info["pair"], "steps": step["t"],
                            "success": step["success"], "final_errors": step["errors"]})
    finally:
        client.close_session(session)
    return client.job_result(run["job"])["summary"]


def play_benchmark(client: Client, task: str, policy: Policy, *, offsets: list[int] | None = None,
                   pairs_per_offset: int | None = None, seed: int = 0, modalities: list[str] | None = None,
                   on_record: Callable[[dict], None] | None = None, name: str | None = None) -> dict:
    """Play the benchmark pairs of TASK with POLICY through sessions and return the metrics
    summary (docs/protocol.md section 6) of the records the server's `close` returned.
    `name` names the submission (default: the policy's name)."""
    started, clock = _now(), time.perf_counter()
    hello = client.hello()
    info = client.benchmark_info()
    pairs = benchmark_pairs(info, task, offsets, pairs_per_offset)
    records = []
    for offset, indices in pairs.items():
        for pair in indices:
            record = play_episode(client, task, offset, pair, policy, seed=seed, modalities=modalities)
            records.append(record)
            if on_record is not None:
                on_record(record)
    policy_name = getattr(policy, "__name__", type(policy).__name__)
    summary = summarise_episodes(
        records,
        submission={"kind": SubmissionKind.STREAM, "name": name or policy_name, "policy": policy_name},
        benchmark={"version": info["version"], "task": task, "offsets": list(pairs),
                   "pairs_per_offset": pairs_per_offset, "pairs": {str(o): v for o, v in pairs.items()}})
    # The section 6 keys this process can know; the episodes ran on the server, so its
    # version is `contactworld_pybullet`, while python and numpy are this client's.
    summary["provenance"] = {
        "benchmark_version": hello["benchmark"], "checkpoint_sha256": None,
        "contactworld_pybullet": hello["server_version"], "client_version": cw_client.__version__,
        "python": platform.python_version(), "numpy": np.__version__, "started": started, "finished": _now(),
        "seconds": time.perf_counter() - clock}
    return summary


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")
