"""Episode records in the protocol's form (docs/protocol.md, section 6).

Planned episodes (checkpoint jobs) and streamed ones (sessions) both end as an
`EpisodeRecord` and leave through `wire_record`, so the two kinds of submission are scored
from identical records. Pairs are named on the wire by their index among the pairs of
their offset (0..99), the way `open` asks for them. `hard` says whether the pair started
hard (`cw_server.tasks.success`: an initial error above twice its tolerance); `sim_fault`
is nil unless a simulator fault ended the episode (then it is a failure, and says what
happened).
"""
from __future__ import annotations

from cw_server.planning.runner import EpisodeRecord
from cw_server.tasks.success import PoseErrors


def wire_record(record: EpisodeRecord, *, seed: int, pair: int) -> dict:
    """`record` as the protocol's episode record; `pair` is the wire index
    (TaskPairs.index_in_offset)."""
    return {
        "task": record.task_id, "pair": int(pair), "offset": int(record.offset),
        "budget": int(record.budget), "seed": int(seed), "steps": int(record.steps), "success": bool(record.success),
        "steps_to_success": int(record.steps) if record.success else None, "truncated": bool(record.truncated),
        "initial_errors": dict(record.initial_errors), "final_errors": dict(record.final_errors),
        "hard": PoseErrors.from_dict(record.initial_errors).hard, "sim_fault": record.sim_fault,
        "planning_cost": float(record.costs[-1]) if record.costs else None,
        "plan_ms_median": record.to_dict()["plan_ms_median"], "actions": record.actions,
    }
