"""One benchmark pair played by an external action stream (a client's own policy).

This is what a server session runs: the same pair restore, goal rendering, success test
and episode record as a checkpoint job, so an action-stream submission and a planned one
are scored identically. The episode is over on success or when the budget is spent;
stepping after that is refused, as is a malformed action (which changes nothing). A
simulator fault (`cw_server.sim.faults`) ends the episode too, as a failure whose record
says what happened in `sim_fault`.
"""
from __future__ import annotations

import numpy as np

from cw_server.data.pairs import goal_observation, load_pairs
from cw_server.env import make_env
from cw_server.eval.records import wire_record
from cw_server.planning.runner import EpisodeRecord
from cw_server.sim.controller import validate_action
from cw_server.sim.state import SimState


class EpisodeOver(RuntimeError):
    """A step after the episode ended (success or budget), or before it started."""


class StreamEpisode:
    def __init__(self, task: str, offset: int, pair: int, modalities: tuple[str, ...], seed: int = 0) -> None:
        pairs = load_pairs(task)
        chosen = pairs.with_offset(offset)
        if not 0 <= pair < len(chosen):
            raise IndexError(f"pair {pair} out of range: offset {offset} of {task} has {len(chosen)} pairs")
        self.pair = chosen[pair]
        self.wire_pair = pairs.index_in_offset(self.pair)
        self.seed = int(seed)
        self.env = make_env(task, modalities=modalities, seed=seed)
        self.record: EpisodeRecord | None = None
        self.done = False

    @property
    def budget(self) -> int:
        return self.pair.budget

    @property
    def t(self) -> int:
        return 0 if self.record is None else self.record.steps

    def reset(self) -> dict:
        """Restore the pair's initial state: {obs, goal_obs, budget, t}."""
        goal_obs = goal_observation(self.env, self.pair)
        state = SimState.from_vector(self.pair.initial_state, like=self.env.get_state())
        obs, info = self.env.reset(options={"state": state, "goal": self.pair.goal})
        p = self.pair
        self.record = EpisodeRecord(task_id=p.task_id, pair_index=p.index, offset=p.offset, budget=p.budget)
        self.record.initial_errors = self.record.final_errors = _floats(info["errors"])
        self.done = False
        return {"obs": obs, "goal_obs": goal_obs, "budget": self.budget, "t": 0}

    def step(self, action) -> dict:
        """Act once; ActionError (nothing changes) for a malformed action, EpisodeOver when done."""
        if self.record is None:
            raise EpisodeOver("reset the session before stepping")
        if self.done:
            raise EpisodeOver(f"the episode is over (t = {self.t}, success = {self.record.success}); reset or close")
        validated = validate_action(action, self.env.action_space.shape[0])
        obs, _, terminated, truncated, info = self.env.step(validated)
        record = self.record
        record.actions.append([float(a) for a in validated])
        record.errors.append(_floats(info["errors"]))
        record.final_errors = record.errors[-1]
        record.steps += 1
        record.success = bool(terminated)
        record.sim_fault = info.get("sim_fault")
        record.truncated = bool(truncated) and not terminated and record.sim_fault is None
        self.done = bool(terminated or truncated) or record.steps >= record.budget
        return {"obs": obs, "t": record.steps, "done": self.done, "success": record.success,
                "truncated": record.truncated, "errors": record.final_errors, "sim_fault": record.sim_fault}

    def wire_record(self) -> dict | None:
        """The episode record (nil before the first reset)."""
        return None if self.record is None else wire_record(self.record, seed=self.seed, pair=self.wire_pair)

    def close(self) -> None:
        self.env.close()


def _floats(errors: dict) -> dict[str, float]:
    return {key: float(np.asarray(value)) for key, value in errors.items()}
