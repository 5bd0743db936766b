"""Who plays a chunk of benchmark pairs: a checkpoint's planner or a built-in baseline.

A player turns one unit of an evaluation (a planner seed and a lockstep batch of pairs,
`EvaluationSpec.chunks`) into the protocol's episode records. Every job is played through
these by its backend (cw_server.eval.backends: `player_of(work)`), whoever drives it (a
server job, `cw-server evaluate`, a batch: cw_server.eval.driver), so a job and a batch
entry of the same checkpoint and spec get the same records.

`on_record` is called as each episode ends (with its wire record), for progress per
episode; persistence stays per unit, so a resumed run plans exactly the batches an
uninterrupted one does.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np

from cw_server.data.pairs import Pair
from cw_server.env import make_env
from cw_server.eval.baselines import BASELINES
from cw_server.eval.records import wire_record
from cw_server.eval.runner import lockstep_episodes
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.stream import PairEpisode
from cw_server.model.identity import content_hash
from cw_server.model.kinds import load_world_model
from cw_server.planning.cem import CEMConfig, CEMPlanner, PlanningModel
from cw_server.sim.state import SimState

if TYPE_CHECKING:
    from cw_server.eval.backends.base import Work

OnRecord = Callable[[dict], None]


class Player(Protocol):
    def play(self, seed: int, pairs: Sequence[Pair], on_record: OnRecord | None = None) -> list[dict]: ...

    def close(self) -> None: ...


class CheckpointPlayer:
    """CEM planning with a loaded checkpoint in `spec.envs` lockstep environments."""

    def __init__(self, loaded, spec: EvaluationSpec) -> None:
        """`loaded`: what cw_server.model.kinds.load_world_model returns (either kind)."""
        self.loaded, self.spec = loaded, spec
        count = min(spec.envs, len(spec.pairs()))
        self.envs = [make_env(spec.task, modalities=loaded.config.modalities) for _ in range(count)]

    def play(self, seed: int, pairs: Sequence[Pair], on_record: OnRecord | None = None) -> list[dict]:
        records: list[dict] = [{}] * len(pairs)
        for index, record in self.episodes(seed, pairs):
            if on_record is not None:
                on_record(record)
            records[index] = record
        return records

    def episodes(self, seed: int, pairs: Sequence[Pair]) -> Iterator[tuple[int, dict]]:
        """The unit's wire records as each episode ends, with its index in `pairs`: what a
        Ray actor streams to its driver for progress per episode."""
        config = CEMConfig(seed=seed, rollout_precision=self.spec.rollout_precision)
        planner = CEMPlanner(cast(PlanningModel, self.loaded.model), config)
        for index, record in lockstep_episodes(self.envs, planner, list(pairs), threads=self.spec.threads):
            yield index, wire_record(record, seed=seed)

    def close(self) -> None:
        for env in self.envs:
            env.close()


class BaselinePlayer:
    """A named baseline (baselines.BASELINES) played as an action stream, one episode after
    another in one environment, through the same episode recorder as a client's session.
    Its generator is seeded by (seed, pair), so every episode's actions are fixed whatever
    else runs; every episode starts from its pair's restore, so sharing the environment
    changes no record. The environment renders only the baseline's modalities (none for
    zero, hold, random, reach and replay: physics alone), and the live state is read only
    for a baseline that `reads_state`.

    `render` adds observations the baseline does not read. They change no record (a render
    reads the simulator and never writes it; tests/eval/test_baseline_cost.py), only the
    cost: benchmarks/bench_baselines.py plays both ways to measure what rendering costs."""

    def __init__(self, name: str, task: str, *, render: tuple[str, ...] = ()) -> None:
        if name not in BASELINES:
            raise KeyError(f"no baseline {name!r}; known: {sorted(BASELINES)}")
        self.baseline = BASELINES[name]
        self.env = make_env(task, modalities=tuple(dict.fromkeys(self.baseline.modalities + tuple(render))))

    def play(self, seed: int, pairs: Sequence[Pair], on_record: OnRecord | None = None) -> list[dict]:
        records = []
        for pair in pairs:
            record = self.play_one(seed, pair)
            if on_record is not None:
                on_record(record)
            records.append(record)
        return records

    def play_one(self, seed: int, pair: Pair) -> dict:
        episode = PairEpisode(self.env, pair, seed)
        first = episode.reset()
        initial = SimState.from_vector(pair.initial_state, like=self.env.get_state())
        rng = np.random.default_rng([seed, pair.row])
        policy = self.baseline.make(pair, initial, first["goal_obs"], rng)
        obs, t, done = first["obs"], 0, pair.budget <= 0
        while not done:
            state = self.env.get_state() if self.baseline.reads_state else None
            result = episode.step(policy(t, obs, state))
            obs, t, done = result["obs"], t + 1, result["done"]
        record = episode.wire_record()
        assert record is not None  # reset made one
        return record

    def close(self) -> None:
        self.env.close()


def load_planned(source: str, spec: EvaluationSpec, expected_content_hash: str | None):
    """The checkpoint at `source`, loaded safely for `spec`, refused unless its content hash is
    the expected one: the file must be what was planned."""
    loaded = load_world_model(source, threads=spec.threads)
    if expected_content_hash is not None and content_hash(loaded) != expected_content_hash:
        raise ValueError(f"checkpoint {source} changed: its content hash is not the planned {expected_content_hash}")
    return loaded


def player_of(work: Work) -> Player:
    """The player of a backend's work: the baseline it names, or its loaded checkpoint."""
    if work.baseline is not None:
        return BaselinePlayer(work.baseline, work.spec.task)
    return CheckpointPlayer(work.loaded, work.spec)
