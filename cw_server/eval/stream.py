"""Benchmark pairs played by an external action stream (a client's own policy).

This is what a server session runs, with the same pair restore, goal rendering, success
test and episode recorder (`records`) as a checkpoint job, so an action-stream submission
and a planned one are scored identically. An episode is over on success, a simulator fault
(`cw_server.sim.faults`; a failure whose record says what happened in `sim_fault`) or when
the budget is spent; stepping after that is refused, as is a malformed action (which
changes nothing).

Two kinds of session play pairs:

* `StreamEpisode` (`open`): free practice on one pair of the public split. Every step
  answers with the pose errors and success, `reset` restarts the pair at any time, and
  nothing is stored: practice never reaches a leaderboard.
* `ScoredRun` (`run_begin`): the server-recorded run. The pairs and their order are fixed
  here, one episode at a time: `reset` starts the next episode and is refused once the
  current one has been stepped and is not over (a failed attempt cannot be erased); a step
  says only `done` until the episode has ended, then its errors and success. The run is a
  job of the results store (opened there when the run begins): each finished episode is
  written into the store with the run's progress, and after the last one the metrics
  summary, computed with the same code as a checkpoint job's (`summary`,
  `cw_client.shared.metrics`), is stored and then written to the run's job folder from the
  store.

No torch here: a session worker never imports it (tests/service/test_scored_runs.py).
"""
from __future__ import annotations

import time
from pathlib import Path

from cw_client.shared.metrics import summarise_episodes
from cw_client.shared.vocabulary import SubmissionKind
from cw_server.data.pairs import (
    BENCHMARK_DIR,
    MANIFEST_PATH,
    Pair,
    TaskPairs,
    goal_observation,
    load_pairs,
    read_manifest,
    restore_pair,
    split_of,
)
from cw_server.env import make_env
from cw_server.eval.job_folder import JobFolder
from cw_server.eval.progress import Progress
from cw_server.eval.records import EpisodeRecord, record_step, start_record, wire_record
from cw_server.eval.spec import full_slice
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.eval.summary import benchmark_block, provenance
from cw_server.provenance import now
from cw_server.sim.controller import validate_action

PRACTICE_SEED = 0  # the `seed` of a practice record unless `open` names one


class EpisodeOver(RuntimeError):
    """A step after the episode ended (success or budget), or before it started."""


class ResetRefused(RuntimeError):
    """A scored run's `reset` after the current episode's first step, before it is over."""


class PairEpisode:
    """One pair played in `env`, recorded by the one recorder."""

    def __init__(self, env, pair: Pair, seed: int) -> None:
        self.env, self.pair, self.seed = env, pair, int(seed)
        self.record: EpisodeRecord | None = None

    def reset(self) -> dict:
        """Restore the pair's initial state: {obs, goal_obs, budget, t}."""
        goal_obs = goal_observation(self.env, self.pair)
        obs, info = restore_pair(self.env, self.pair)
        self.record = start_record(self.pair, info)
        return {"obs": obs, "goal_obs": goal_obs, "budget": self.pair.budget, "t": 0}

    def step(self, action) -> dict:
        """Act once; ActionError (nothing changes) for a malformed action, EpisodeOver when done."""
        record = self.record
        if record is None:
            raise EpisodeOver("reset the session before stepping")
        if record.done:
            raise EpisodeOver(f"the episode is over (t = {record.steps}, success = {record.success}); reset or close")
        validated = validate_action(action, self.env.action_space.shape[0])
        obs, _, _, truncated, info = self.env.step(validated)
        record_step(record, validated, info, truncated)
        return {"obs": obs, "t": record.steps, "done": record.done, "success": record.success,
                "truncated": record.truncated, "errors": record.final_errors, "sim_fault": record.sim_fault}

    @property
    def stepped(self) -> bool:
        return self.record is not None and self.record.steps > 0

    def wire_record(self) -> dict | None:
        """The episode record (nil before the first reset)."""
        return None if self.record is None else wire_record(self.record, seed=self.seed)


class StreamEpisode:
    """A practice session: one pair, reset at will, full feedback, nothing stored.

    `seed` changes nothing in the simulation (an episode starts from the pair's exact state
    and has no randomness); it is the `seed` the record carries, the repetition index the
    metrics average over, as planner seeds are for checkpoint jobs."""

    def __init__(self, task: str, offset: int, pair: int, modalities: tuple[str, ...], seed: int = PRACTICE_SEED,
                 directory: Path = BENCHMARK_DIR) -> None:
        pairs = load_pairs(task, directory)
        chosen = pairs.with_offset(offset)
        if not 0 <= pair < len(chosen):
            raise IndexError(f"pair {pair} out of range: offset {offset} of {task} has {len(chosen)} pairs")
        self.env = make_env(task, modalities=modalities)
        self.episode = PairEpisode(self.env, chosen[pair], seed)

    @property
    def budget(self) -> int:
        return self.episode.pair.budget

    def reset(self) -> dict:
        return self.episode.reset()

    def step(self, action) -> dict:
        return self.episode.step(action)

    def wire_record(self) -> dict | None:
        return self.episode.wire_record()

    def close(self) -> dict:
        self.env.close()
        return {"record": self.wire_record()}


class ScoredRun:
    """A server-recorded run: `plan` fixes the pairs ([(offset, wire pair)], in play order);
    the run is job `job` (owned by `owner`) of the results store at `store`, which it opens
    there and writes its episodes, progress and summary into; the summary also goes to
    `folder` (the run's job folder) once it is stored."""

    def __init__(self, task: str, plan: list[tuple[int, int]], modalities: tuple[str, ...], folder: Path, *,
                 submission: dict, pairs_per_offset: int | None, store: Path, job: str, owner: str | None = None,
                 directory: Path = BENCHMARK_DIR) -> None:
        if not plan:
            raise ValueError("a scored run needs at least one pair")
        self.task, self.folder, self.directory = task, JobFolder(Path(folder)), directory
        self.submission, self.pairs_per_offset = dict(submission), pairs_per_offset
        pairs: TaskPairs = load_pairs(task, directory)
        by_offset = {o: pairs.with_offset(o) for o in {offset for offset, _ in plan}}
        self.plan = [by_offset[offset][index] for offset, index in plan]
        self.job = job
        self.store = ResultStore(store)
        try:
            self.store.open_job(self._job_record(), Submission(kind=SubmissionKind.STREAM, name=self.submission["name"],
                                                               owner=owner, modalities=tuple(modalities)),
                                created=now())
            self.env = make_env(task, modalities=modalities)
        except BaseException:
            self.store.close()
            raise
        self.current: PairEpisode | None = None
        self.records: list[dict] = []
        self.started, self.clock = now(), time.perf_counter()

    def _job_record(self) -> JobRecord:
        """The run as the store records it: exactly its pairs, seed 0, no planner."""
        offsets = list(dict.fromkeys(pair.offset for pair in self.plan))
        pairs = {str(o): [pair.pair for pair in self.plan if pair.offset == o] for o in offsets}
        manifest = read_manifest(self.directory / MANIFEST_PATH.name)
        return JobRecord(id=self.job, task=self.task, benchmark_version=manifest["benchmark_version"],
                         offsets=tuple(offsets), pairs=pairs, seeds=(0,),
                         full=full_slice(self.task, pairs, self.directory), pairs_per_offset=self.pairs_per_offset,
                         split=split_of(manifest))

    @property
    def episodes(self) -> int:
        return len(self.plan)

    @property
    def finished(self) -> bool:
        return len(self.records) == self.episodes

    def _where(self) -> dict:
        return {"episode": len(self.records), "episodes": self.episodes}

    def reset(self) -> dict:
        """Start the next episode (or restart the current one before its first step)."""
        current = self.current
        if current is not None and current.record is not None and current.stepped and not current.record.done:
            raise ResetRefused(f"episode {len(self.records)} of this scored run has been stepped "
                               f"(t = {current.record.steps}) and is not over: it cannot be reset")
        if current is None or current.stepped:
            if self.finished:
                raise EpisodeOver(f"the run is over: all {self.episodes} episodes were played; close the session")
            self.current = current = PairEpisode(self.env, self.plan[len(self.records)], seed=0)
        reply = current.reset()
        return {**reply, **self._where(), "offset": current.pair.offset, "pair": current.pair.pair}

    def step(self, action) -> dict:
        """A step; `errors`, `success`, `truncated` and `sim_fault` only once the episode is over."""
        if self.current is None:
            raise EpisodeOver("reset the session before stepping: reset starts the run's next episode")
        reply = self.current.step(action)
        where = self._where()
        if not reply["done"]:
            return {"obs": reply["obs"], "t": reply["t"], "done": False, **where}
        record = self.current.wire_record()
        assert record is not None, "a stepped episode has a record"
        self.records.append(record)
        self.store.add_episodes(self.job, [record])
        untimed = Progress(done=len(self.records), total=self.episodes).to_dict()
        del untimed["eta_s"]  # a client paces a stream run: no ETA
        self.store.set_progress(self.job, untimed)
        if self.finished:
            self._write_summary()
        return {**reply, **where, "run_finished": self.finished}

    def _write_summary(self) -> None:
        offsets = list(dict.fromkeys(pair.offset for pair in self.plan))
        pairs = {o: [pair.pair for pair in self.plan if pair.offset == o] for o in offsets}
        summary = summarise_episodes(self.records, submission=self.submission,
                                     benchmark=benchmark_block(self.task, offsets, self.pairs_per_offset, pairs,
                                                               self.directory))
        summary["provenance"] = provenance(self.started, time.perf_counter() - self.clock, threads=1,
                                           directory=self.directory)
        self.store.finish(self.job, summary, finished=now())
        stored = self.store.summary(self.job)
        assert stored is not None  # just stored
        self.folder.write_summary(stored)

    def close(self) -> dict:
        self.env.close()
        self.store.close()
        return {"record": self.records[-1] if self.records else None, "episodes_played": len(self.records),
                "episodes": self.episodes, "finished": self.finished}
