"""A pair played by a policy of the step index: pair replay and the no-model baselines.

`play_pair` restores the pair and records the episode with the one recorder
(`cw_server.eval.records`), so a replay or a baseline is scored exactly as a checkpoint
job or a session would score the same actions.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cw_server.data.pairs import Pair, restore_pair
from cw_server.eval.records import EpisodeRecord, record_step, start_record


def play_pair(env, pair: Pair, policy: Callable[[int], np.ndarray], steps: int | None = None) -> EpisodeRecord:
    """Restore the pair's initial state and act with `policy(t)` until the episode is over
    (success, fault, budget) or after `steps` steps when given."""
    _, info = restore_pair(env, pair)
    record = start_record(pair, info)
    limit = pair.budget if steps is None else steps
    while not record.done and record.steps < limit:
        action = policy(record.steps)
        _, _, _, truncated, info = env.step(action)
        record_step(record, action, info, truncated)
    return record


def replay_actions(pair: Pair) -> Callable[[int], np.ndarray]:
    """The policy that replays the pair's held-out actions (the upper bound: it reaches the goal)."""
    return lambda t: pair.actions[min(t, pair.offset - 1)]
