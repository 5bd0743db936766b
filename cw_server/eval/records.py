"""The one episode recorder, and episode records in the protocol's form (docs/protocol.md, section 6).

Every scored or practised episode is recorded here, whoever chooses its actions: checkpoint
jobs (the closed-loop runner), action-stream sessions and scored runs (`stream`), and pair
replay and the baselines (`play`). A record starts from the restored pair (`start_record`)
and each step is logged by `record_step`, which alone decides what a step means: success is
the environment's `info["success"]` (the paper's criterion; False after a simulator fault),
the episode is over on success, a simulator fault, the environment's own step limit or when
the pair's budget is spent, and `truncated` has Gymnasium's meaning: the episode is over
without success (its time limit, the budget or the step limit, ran out, or a simulator
fault cut it off), as the local environment and `RemoteEnv` say. So the kinds of submission
are scored from identical records, and a job's actions replayed through a session give the
job's record (tests/service/test_scoring_parity.py).

Records leave through `wire_record`. Pairs are named on the wire by their index among the
pairs of their offset (0..99), the way `open` asks for them. `hard` says whether the pair
started hard (`cw_server.tasks.success`: an initial error above twice its tolerance);
`contact` says whether the pair needs contact (the privileged `reach` oracle fails it,
`cw_server.data.difficulty`; nil for a pair file without the label), and `episode`
names the held-out episode the pair was drawn from (an index among the task's episodes,
not its seed), so that intervals can resample episodes, whose pairs at different offsets
are correlated (`cw_client.shared.intervals`). `sim_fault` is nil unless a simulator fault ended
the episode (then it is a failure, and says what happened). This module needs no torch: session workers import it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from cw_server.data.pairs import Pair
from cw_server.tasks.success import PoseErrors


@dataclass
class EpisodeRecord:
    task_id: str
    row: int  # Pair.row
    pair: int  # Pair.pair: the wire index
    offset: int
    budget: int
    episode: int | None = None  # Pair.episode
    contact: bool | None = None  # Pair.contact
    success: bool = False
    steps: int = 0
    truncated: bool = False  # over without success: a time limit (budget, step limit) or a fault cut it off
    sim_fault: str | None = None  # what was unphysical when a simulator fault ended the episode
    initial_errors: dict[str, float] = field(default_factory=dict)
    final_errors: dict[str, float] = field(default_factory=dict)
    goal_ms: float = 0.0  # planner.reset: encoding the goal (planned episodes)
    costs: list[float] = field(default_factory=list)  # planning cost at each step, before acting (planned)
    errors: list[dict[str, float]] = field(default_factory=list)  # pose errors after each step
    plan_ms: list[float] = field(default_factory=list)  # wall time of each plan call (planned)
    actions: list[list[float]] = field(default_factory=list)  # executed actions
    done: bool = False  # the episode is over: no further step is recorded

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        times = np.asarray(self.plan_ms, dtype=float)
        data["plan_ms_median"] = float(np.median(times)) if times.size else None
        data["plan_ms_p95"] = float(np.percentile(times, 95)) if times.size else None
        return data


def start_record(pair: Pair, info: dict) -> EpisodeRecord:
    """The record of an episode of `pair`, from the `info` of the restore that began it."""
    record = EpisodeRecord(task_id=pair.task_id, row=pair.row, pair=pair.pair, offset=pair.offset,
                           budget=pair.budget, episode=pair.episode, contact=pair.contact)
    record.initial_errors = record.final_errors = _floats(info["errors"])
    record.done = record.budget <= 0
    return record


def record_step(record: EpisodeRecord, action: np.ndarray, info: dict, truncated: bool, *,
                cost: float | None = None, plan_ms: float | None = None) -> bool:
    """Log one executed step (`info` and `truncated` as the environment's step returned them);
    True when the episode is over."""
    if record.done:
        raise ValueError("the episode is over; nothing more is recorded")
    if cost is not None:
        record.costs.append(float(cost))
    if plan_ms is not None:
        record.plan_ms.append(float(plan_ms))
    record.actions.append([float(a) for a in np.asarray(action).ravel()])
    record.errors.append(_floats(info["errors"]))
    record.steps += 1
    record.final_errors = record.errors[-1]
    record.success = bool(info["success"])
    record.sim_fault = info.get("sim_fault")
    record.done = (record.success or record.sim_fault is not None or bool(truncated)
                   or record.steps >= record.budget)
    record.truncated = record.done and not record.success
    return record.done


def wire_record(record: EpisodeRecord, *, seed: int) -> dict:
    """`record` as the protocol's episode record (its `pair` is the wire index, Pair.pair)."""
    return {
        "task": record.task_id, "pair": int(record.pair), "offset": int(record.offset),
        "budget": int(record.budget), "seed": int(seed), "steps": int(record.steps), "success": bool(record.success),
        "steps_to_success": int(record.steps) if record.success else None, "truncated": bool(record.truncated),
        "initial_errors": dict(record.initial_errors), "final_errors": dict(record.final_errors),
        "hard": PoseErrors.from_dict(record.initial_errors).hard, "contact": record.contact,
        "episode": record.episode, "sim_fault": record.sim_fault,
        "planning_cost": float(record.costs[-1]) if record.costs else None,
        "plan_ms_median": record.to_dict()["plan_ms_median"], "actions": record.actions,
    }


def _floats(errors: dict) -> dict[str, float]:
    return {key: float(np.asarray(value)) for key, value in errors.items()}
