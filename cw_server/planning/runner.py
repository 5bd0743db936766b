"""Closed-loop evaluation of a planner on held-out initial-goal pairs.

One episode (`run_pair`): render the goal observation from the pair's goal state, let the
planner encode it (`planner.reset`, seeded with the pair's index as its stream), restore
the pair's initial state with the pair's goal, then plan and step until success or the
pair's budget (15/30/45/60 steps for offsets 12/24/36/48). Every step records the
planner's cost, the pose errors after acting (env info["errors"]), the planning time and
the action; the record ends with success, steps and the final errors. A step on which the
environment reports a simulator fault (`info["sim_fault"]`) ends the episode as a failure
and the record keeps what happened in `sim_fault`.

`run_pairs_parallel` runs several environments in lockstep through one `plan_batch` per
control step (the paper evaluates 100 parallel environments). Each environment's
generator is seeded from its pair's index exactly as in `run_pair`, so a pair gets the
same record either way (bit-identical for a row-wise-exact model, up to float rounding of
batched products for a neural one); its `plan_ms` is then the whole batch's time.

A planner here is anything with `reset(goal_obs, stream=...)`, `plan(obs) -> action` and
`last_result.cost` (CEMPlanner); `run_pairs_parallel` also needs `reset_batch` and
`plan_batch(obs_list, envs=...)`.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from cw_server.data.pairs import Pair, goal_observation
from cw_server.planning.cem import torch_threads
from cw_server.sim.state import SimState


@dataclass
class EpisodeRecord:
    task_id: str
    pair_index: int
    offset: int
    budget: int
    success: bool = False
    steps: int = 0
    truncated: bool = False  # the environment's own step limit ended the episode
    sim_fault: str | None = None  # what was unphysical when a simulator fault ended the episode
    initial_errors: dict[str, float] = field(default_factory=dict)
    final_errors: dict[str, float] = field(default_factory=dict)
    goal_ms: float = 0.0  # planner.reset: encoding the goal
    costs: list[float] = field(default_factory=list)  # planning cost at each step (before acting)
    errors: list[dict[str, float]] = field(default_factory=list)  # pose errors after each step
    plan_ms: list[float] = field(default_factory=list)  # wall time of each plan call
    actions: list[list[float]] = field(default_factory=list)  # executed actions

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        times = np.asarray(self.plan_ms, dtype=float)
        data["plan_ms_median"] = float(np.median(times)) if times.size else None
        data["plan_ms_p95"] = float(np.percentile(times, 95)) if times.size else None
        return data


def _restore(env, pair: Pair):
    state = SimState.from_vector(pair.initial_state, like=env.get_state())
    return env.reset(options={"state": state, "goal": pair.goal})


def _record(pair: Pair) -> EpisodeRecord:
    return EpisodeRecord(task_id=pair.task_id, pair_index=pair.index, offset=pair.offset, budget=pair.budget)


def _floats(errors: dict) -> dict[str, float]:
    return {key: float(value) for key, value in errors.items()}


def _log_step(record: EpisodeRecord, cost: float, ms: float, action: np.ndarray, info: dict,
              terminated: bool, truncated: bool) -> bool:
    """Append one step; True when the episode is over."""
    record.costs.append(float(cost))
    record.plan_ms.append(float(ms))
    record.actions.append([float(a) for a in np.asarray(action).ravel()])
    record.errors.append(_floats(info["errors"]))
    record.steps += 1
    record.final_errors = record.errors[-1]
    record.success = bool(info["success"])
    record.sim_fault = info.get("sim_fault")
    record.truncated = bool(truncated) and not terminated and record.sim_fault is None
    return bool(terminated or truncated) or record.steps >= record.budget


def run_pair(env, planner, pair: Pair, *, threads: int | None = None) -> EpisodeRecord:
    """One closed-loop episode of `planner` on `pair` in `env` (made with the model's modalities)."""
    with torch_threads(threads):
        record = _record(pair)
        goal_obs = goal_observation(env, pair)
        start = time.perf_counter()
        planner.reset(goal_obs, stream=pair.index)
        record.goal_ms = (time.perf_counter() - start) * 1e3
        obs, info = _restore(env, pair)
        record.initial_errors = record.final_errors = _floats(info["errors"])
        done = record.budget <= 0
        while not done:
            start = time.perf_counter()
            action = planner.plan(obs)
            ms = (time.perf_counter() - start) * 1e3
            cost = float(np.asarray(planner.last_result.cost).ravel()[0])
            obs, _, terminated, truncated, info = env.step(action)
            done = _log_step(record, cost, ms, action, info, terminated, truncated)
    return record


def run_pairs(env, planner, pairs: Iterable[Pair], *, threads: int | None = None,
              on_record: Callable[[EpisodeRecord], None] | None = None) -> list[EpisodeRecord]:
    """`run_pair` over `pairs`, one after the other in one environment."""
    records = []
    for pair in pairs:
        record = run_pair(env, planner, pair, threads=threads)
        if on_record is not None:
            on_record(record)
        records.append(record)
    return records


def run_pairs_parallel(envs: Sequence, planner, pairs: Sequence[Pair], *, threads: int | None = None,
                       on_record: Callable[[EpisodeRecord], None] | None = None) -> list[EpisodeRecord]:
    """The pairs in chunks of len(envs), each chunk in lockstep with one `plan_batch` per
    step over the environments still running. Records come back in the order of `pairs`;
    `on_record` is called as each episode ends, in the order they end."""
    if not envs:
        raise ValueError("no environments")
    records: list[EpisodeRecord] = []
    with torch_threads(threads):
        for begin in range(0, len(pairs), len(envs)):
            chunk = list(pairs[begin : begin + len(envs)])
            records += _run_chunk(list(envs[: len(chunk)]), planner, chunk, on_record)
    return records


def _run_chunk(envs: list, planner, pairs: list[Pair],
               on_record: Callable[[EpisodeRecord], None] | None) -> list[EpisodeRecord]:
    """One lockstep batch; `on_record` hears of each episode as it ends (progress per episode)."""
    records = [_record(pair) for pair in pairs]
    goals = [goal_observation(env, pair) for env, pair in zip(envs, pairs, strict=True)]
    start = time.perf_counter()
    planner.reset_batch(goals, streams=[pair.index for pair in pairs])
    goal_ms = (time.perf_counter() - start) * 1e3
    observations = []
    for env, pair, record in zip(envs, pairs, records, strict=True):
        obs, info = _restore(env, pair)
        observations.append(obs)
        record.goal_ms = goal_ms
        record.initial_errors = record.final_errors = _floats(info["errors"])
    active = [i for i, record in enumerate(records) if record.budget > 0]
    for record in records:
        if record.budget <= 0 and on_record is not None:
            on_record(record)
    while active:
        start = time.perf_counter()
        actions = planner.plan_batch([observations[i] for i in active], envs=active)
        ms = (time.perf_counter() - start) * 1e3
        costs = np.asarray(planner.last_result.cost).ravel()
        still = []
        for j, i in enumerate(active):
            obs, _, terminated, truncated, info = envs[i].step(actions[j])
            observations[i] = obs
            if not _log_step(records[i], costs[j], ms, actions[j], info, terminated, truncated):
                still.append(i)
            elif on_record is not None:
                on_record(records[i])
        active = still
    return records
