"""Building the held-out pairs from their seeds, in parallel and deterministically.

One pair per held-out episode per offset. Candidate episode `i` of a task runs the noisy
expert from held-out seed `episode_seed(HELDOUT, i)` (physics only, no observations).
For each offset the episode is long enough for, its start is drawn uniformly among the
valid starts by `default_rng([PAIR_DRAW_SEED, offset, seed])`. The pair's goal is then
made by restoring the start state into a freshly rebuilt world (`env.reset(options=
{"state": ...})`, exactly what `play_pair` does) and replaying the stored float32 actions:
the goal state and poses are what that replay reaches, so replaying any pair from its
initial state reaches its goal bit for bit, whether or not the live expert run agrees.
A pair the success criterion counts as solved at step 0 is rejected (that episode gives
no pair for that offset). Each offset takes the first PAIRS_PER_OFFSET accepted pairs in
seed order, so every pair of an offset comes from a different episode.

Every candidate episode is a pure function of (task, seed), so the pairs are the same for
any number of worker processes; workers only change how many candidates run at once.

Contact labels and the contact slice (benchmark v4 on). Every pair is labelled `contact`
when the privileged `reach` oracle fails it (`cw_server.data.difficulty.reach_solves`:
restore the pair, drive the hand straight to the goal's end-effector pose from the live
state, within the pair's budget). Beside the paper-protocol slice (the pairs above) each
offset gets a `contact` slice: further pairs from the SAME held-out episodes as that
offset's paper pairs, at other starts, that reach fails. Per episode and offset the other
valid starts (the paper start excluded) are tried in the order of
`default_rng([CONTACT_DRAW_SEED, offset, seed]).permutation`, at most CONTACT_TRIES of
them; a start solved at step 0 is skipped, and the first start that reach fails gives the
episode's contact pair (its goal made by the same replay as any pair's). The slice takes
the first CONTACT_PAIRS_PER_OFFSET such pairs in seed order among the offset's paper
episodes, one per episode. Where a task's reach oracle solves nearly every window (or its
episodes leave few starts), fewer are found: the manifest entry's `contact_slice` records
how many pairs were found, how many windows were tried and how many of them reach solved,
and `cw-server pairs build` prints the shortfall. The contact rows follow the paper rows
in the file (`cw_server.data.pairs`), so the paper slice's rows are those the older
builder wrote, now with a label.

Splits (`PairDraw`): the shipped pairs are the public `dev` split, drawn from the documented
held-out seeds and PAIR_DRAW_SEED as above. A private `test` split draws the same way from
a secret (`PairDraw.from_secret`, the contents of a seed file): its candidate episode seeds
and its start draw are derived from the secret, in a seed range of their own
(TEST_SEED_BASE and up, above the training and dev ranges), and its manifest records
neither, so nobody without the secret can regenerate its episodes.
"""
from __future__ import annotations

import hashlib
import multiprocessing
import os
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Protocol, cast

import numpy as np

from cw_client.shared.vocabulary import Split
from cw_server.data.demonstration import ExpertEpisode, run_expert_episode
from cw_server.data.difficulty import contact_pairs_per_offset, reach_solves
from cw_server.data.pairs import (
    BUDGETS,
    CONTACT_SLICE,
    EXPERT_NOISE,
    OFFSETS,
    PAIR_DRAW_SEED,
    PAIR_SLICES,
    PAIRS_PER_OFFSET,
    PAPER_SLICE,
    TaskPairs,
)
from cw_server.data.partitions import Partition, episode_seed
from cw_server.env import ContactWorldEnv, make_env
from cw_server.sim.state import SimState
from cw_server.tasks.success import success

PAPER, CONTACT = PAIR_SLICES.index(PAPER_SLICE), PAIR_SLICES.index(CONTACT_SLICE)  # `pair_slice` values
MAX_CANDIDATE_EPISODES = 400  # per task: beyond this the build stops with an error
TEST_SEED_BASE = 2_000_000  # test-split episode seeds lie in [TEST_SEED_BASE, TEST_SEED_BASE + 2**30)
MIN_SECRET_BYTES = 16
CONTACT_DRAW_SEED = 20260613  # documented: the order in which other starts are tried for the contact slice
CONTACT_TRIES = 8  # other starts tried per episode and offset for its contact pair
CONTACT_PAIRS_PER_OFFSET = 50  # the contact slice's size per offset, where the episodes allow


@dataclass(frozen=True)
class PairDraw:
    """Where a split's candidate episodes and pair starts come from: the documented dev
    seeds, or (with `secret`) the private test split's."""

    split: str = Split.DEV
    secret: bytes | None = None

    @classmethod
    def from_secret(cls, secret: bytes) -> PairDraw:
        secret = secret.strip()
        if len(secret) < MIN_SECRET_BYTES:
            raise ValueError(f"the seed file must hold at least {MIN_SECRET_BYTES} bytes of secret; "
                             f"it holds {len(secret)} (e.g. `head -c 32 /dev/urandom | base64 > FILE`)")
        return cls(Split.TEST, secret)

    def _derived(self, *words: object) -> int:
        assert self.secret is not None
        text = b"|".join([self.secret, *(str(w).encode() for w in words)])
        return int.from_bytes(hashlib.sha256(text).digest()[:8], "little")

    def episode_seed(self, index: int) -> int:
        """Seed of candidate episode `index` of the split."""
        if self.secret is None:
            return episode_seed(Partition.HELDOUT, index)
        return TEST_SEED_BASE + self._derived("episode", index) % 2**30

    @property
    def start_seed(self) -> int:
        """The seed of the start draw (`draw_start`)."""
        return PAIR_DRAW_SEED if self.secret is None else self._derived("start")

    @property
    def contact_seed(self) -> int:
        """The seed of the contact slice's start order (`contact_starts`)."""
        return CONTACT_DRAW_SEED if self.secret is None else self._derived("contact")

    @property
    def public(self) -> bool:
        return self.secret is None


DEV_DRAW = PairDraw()


class PairBuildError(RuntimeError):
    """The held-out seed range tried did not yield enough pairs for some offset."""


@dataclass(frozen=True)
class PairCandidate:
    """The pair one episode offers for one offset (replayed from its restored start)."""

    start: int
    initial_state: np.ndarray
    goal_state: np.ndarray
    goal_object_pose: np.ndarray
    goal_ee_pose: np.ndarray
    actions: np.ndarray  # (offset, action_dim) float32
    solved_at_start: bool
    contact: bool = False  # reach fails it (computed only for pairs not solved at start)


@dataclass(frozen=True)
class ContactSearch:
    """The contact slice's search in one episode at one offset: the pair found (None when
    every start tried was solved by reach or at step 0), and what was tried."""

    pair: PairCandidate | None
    tried: int  # starts tried
    reach_solved: int  # of them, solved by reach


@dataclass(frozen=True)
class CandidateEpisode:
    index: int
    seed: int
    completed: bool
    steps: int
    pairs: dict[int, PairCandidate]  # offsets the episode is long enough for (completed episodes only)
    contact: dict[int, ContactSearch] = field(default_factory=dict)  # offsets whose paper pair was accepted


def draw_start(seed: int, offset: int, steps: int, start_seed: int = PAIR_DRAW_SEED) -> int:
    """The documented draw: uniform among the episode's starts whose goal lies in it."""
    return int(np.random.default_rng([start_seed, offset, seed]).integers(0, steps - offset + 1))


def replay(env: ContactWorldEnv, initial: SimState, actions: np.ndarray) -> SimState:
    """The state reached by restoring `initial` (rebuilding the world) and executing `actions`."""
    env.reset(options={"state": initial})
    for action in actions:
        env.step(action)
    return env.get_state()


_ENVS: dict[str, ContactWorldEnv] = {}  # one physics-only environment per task and process


def _env(task_id: str) -> ContactWorldEnv:
    if task_id not in _ENVS:
        _ENVS[task_id] = make_env(task_id)
    return _ENVS[task_id]


def contact_starts(seed: int, offset: int, steps: int, paper_start: int, start_seed: int = CONTACT_DRAW_SEED,
                   tries: int = CONTACT_TRIES) -> list[int]:
    """The documented order of the other starts tried for an episode's contact pair."""
    order = np.random.default_rng([start_seed, offset, seed]).permutation(steps - offset + 1)
    return [int(s) for s in order if s != paper_start][:tries]


def _candidate(env: ContactWorldEnv, episode: ExpertEpisode, start: int, offset: int) -> PairCandidate:
    """The pair starting at `start`: its goal made by replay, its reach label unless it is
    solved at step 0 (then it is rejected anyway)."""
    initial = episode.states[start]
    actions = np.stack(episode.actions[start:start + offset]).astype(np.float32)
    goal = replay(env, initial, actions)
    solved = success(initial, goal)
    contact = not solved and not reach_solves(env, initial, goal, BUDGETS[offset])
    return PairCandidate(start, initial.to_vector(), goal.to_vector(), goal.object_pose, goal.ee_pose, actions,
                         solved, contact)


def _search_contact(env: ContactWorldEnv, episode: ExpertEpisode, seed: int, offset: int, paper_start: int,
                    draw: PairDraw, tries: int) -> ContactSearch:
    tried = solved = 0
    for start in contact_starts(seed, offset, episode.steps, paper_start, draw.contact_seed, tries):
        candidate = _candidate(env, episode, start, offset)
        tried += 1
        if candidate.contact:
            return ContactSearch(candidate, tried, solved)
        solved += not candidate.solved_at_start
    return ContactSearch(None, tried, solved)


def run_candidate(task_id: str, index: int, draw: PairDraw = DEV_DRAW,
                  contact_tries: int = CONTACT_TRIES) -> CandidateEpisode:
    """Candidate episode `index` of a task's split, the pair it offers for each offset
    (labelled by reach) and, where that pair is accepted, its contact-slice search
    (`contact_tries` starts at most; 0 skips the search)."""
    env = _env(task_id)
    seed = draw.episode_seed(index)
    episode = run_expert_episode(env, seed, EXPERT_NOISE, env.task.spec.max_episode_steps)
    pairs: dict[int, PairCandidate] = {}
    contact: dict[int, ContactSearch] = {}
    if episode.completed:
        for offset in OFFSETS:
            if episode.steps < offset:
                continue
            start = draw_start(seed, offset, episode.steps, draw.start_seed)
            pairs[offset] = _candidate(env, episode, start, offset)
            if not pairs[offset].solved_at_start and contact_tries > 0:
                contact[offset] = _search_contact(env, episode, seed, offset, start, draw, contact_tries)
    return CandidateEpisode(index, seed, episode.completed, episode.steps, pairs, contact)


@dataclass
class TaskDraw:
    """Collects a task's candidate episodes (in any order) and selects its pairs in seed order."""

    task_id: str
    action_dim: int
    pairs_per_offset: int = PAIRS_PER_OFFSET
    draw: PairDraw = DEV_DRAW
    contact_pairs_per_offset: int = CONTACT_PAIRS_PER_OFFSET
    contact_tries: int = CONTACT_TRIES
    results: dict[int, CandidateEpisode] = field(default_factory=dict)
    running: set[int] = field(default_factory=set)  # candidates handed out and not yet added

    def add(self, result: CandidateEpisode) -> None:
        self.running.discard(result.index)
        self.results[result.index] = result

    def hand_out(self) -> int:
        """The next candidate to run: the lowest index neither finished nor running (a
        resumed build fills the gaps its journal left first)."""
        index = 0
        while index in self.results or index in self.running:
            index += 1
        if index >= MAX_CANDIDATE_EPISODES:
            chosen, _ = self.selection()
            counts = {o: len(chosen[o]) for o in OFFSETS}
            raise PairBuildError(f"{self.task_id}: {MAX_CANDIDATE_EPISODES} held-out candidate episodes gave only "
                                 f"{counts} pairs per offset (need {self.pairs_per_offset}); too many episodes are "
                                 f"incomplete, shorter than an offset or solved at step 0")
        self.running.add(index)
        return index

    def selection(self) -> tuple[dict[int, list[CandidateEpisode]], int]:
        """Per offset, the episodes whose pair is taken, from the contiguous prefix of
        finished candidates; and the number of candidates that prefix spans."""
        chosen: dict[int, list[CandidateEpisode]] = {offset: [] for offset in OFFSETS}
        index = 0
        while index in self.results and not self._full(chosen):
            result = self.results[index]
            for offset, candidate in result.pairs.items():
                if len(chosen[offset]) < self.pairs_per_offset and not candidate.solved_at_start:
                    chosen[offset].append(result)
            index += 1
        return chosen, index

    def _full(self, chosen: dict[int, list[CandidateEpisode]]) -> bool:
        return all(len(episodes) == self.pairs_per_offset for episodes in chosen.values())

    @property
    def done(self) -> bool:
        return self._full(self.selection()[0])

    def wanted(self) -> int:
        """How many more candidates are worth running now: the largest shortfall of any
        offset among everything finished so far, less what is still running."""
        finished = list(self.results.values())
        shortfall = max(self.pairs_per_offset - sum(offset in r.pairs and not r.pairs[offset].solved_at_start
                                                    for r in finished) for offset in OFFSETS)
        return max(0, shortfall - len(self.running))

    def contact_selection(self) -> dict[int, list[CandidateEpisode]]:
        """Per offset, the paper episodes (in seed order) whose contact pair is taken: the
        first `contact_pairs_per_offset` that found one."""
        chosen, _ = self.selection()
        return {offset: [r for r in episodes if (found := r.contact.get(offset)) is not None
                         and found.pair is not None][:self.contact_pairs_per_offset]
                for offset, episodes in chosen.items()}

    def pairs(self) -> TaskPairs:
        chosen, _ = self.selection()
        contact = self.contact_selection()
        rows: list[tuple[int, PairCandidate, int, int]] = (
            [(offset, result.pairs[offset], result.seed, PAPER) for offset in OFFSETS for result in chosen[offset]]
            + [(offset, cast(PairCandidate, result.contact[offset].pair), result.seed, CONTACT)
               for offset in OFFSETS for result in contact[offset]])
        candidates = [candidate for _, candidate, _, _ in rows]
        actions = np.full((len(rows), max(OFFSETS), self.action_dim), np.nan, dtype=np.float32)
        for i, (offset, candidate, _, _) in enumerate(rows):
            actions[i, :offset] = candidate.actions
        arrays = {
            "offset": np.array([offset for offset, _, _, _ in rows], dtype=np.int64),
            "budget": np.array([BUDGETS[offset] for offset, _, _, _ in rows], dtype=np.int64),
            "episode_seed": np.array([seed for _, _, seed, _ in rows], dtype=np.int64),
            "start": np.array([c.start for c in candidates], dtype=np.int64),
            "initial_state": np.stack([c.initial_state for c in candidates]),
            "goal_state": np.stack([c.goal_state for c in candidates]),
            "goal_object_pose": np.stack([c.goal_object_pose for c in candidates]),
            "goal_ee_pose": np.stack([c.goal_ee_pose for c in candidates]),
            "actions": actions,
            "contact": np.array([c.contact for c in candidates], dtype=bool),
            "pair_slice": np.array([slice_index for _, _, _, slice_index in rows], dtype=np.uint8),
        }
        return TaskPairs(self.task_id, arrays)

    def contact_report(self) -> dict:
        """How the contact slice was found, per offset: pairs found (at most the target),
        windows tried and how many of them reach solved, over the offset's paper episodes."""
        chosen, _ = self.selection()
        found = self.contact_selection()
        report: dict = {"target": self.contact_pairs_per_offset, "tries_per_episode": self.contact_tries,
                        "draw_seed": CONTACT_DRAW_SEED if self.draw.public else None,
                        "pairs_per_offset": {}, "windows_tried": {}, "reach_solved": {}}
        for offset in OFFSETS:
            searches = [r.contact[offset] for r in chosen[offset] if offset in r.contact]
            report["pairs_per_offset"][str(offset)] = len(found[offset])
            report["windows_tried"][str(offset)] = sum(s.tried for s in searches)
            report["reach_solved"][str(offset)] = sum(s.reach_solved for s in searches)
        return report

    def contact_shortfall(self) -> list[str]:
        """One line per offset whose contact slice fell short of its target, saying why."""
        report = self.contact_report()
        chosen, _ = self.selection()
        lines = []
        for offset in OFFSETS:
            key = str(offset)
            found = report["pairs_per_offset"][key]
            if found < self.contact_pairs_per_offset:
                lines.append(f"{self.task_id}: contact slice at offset {offset}: {found} of "
                             f"{self.contact_pairs_per_offset} pairs; reach solved {report['reach_solved'][key]} "
                             f"of the {report['windows_tried'][key]} other windows tried (up to {self.contact_tries} "
                             f"per episode in {len(chosen[offset])} episodes), the rest were solved at step 0")
        return lines

    def manifest_entry(self) -> dict:
        """What the manifest records about how the task's pairs were drawn."""
        pairs = self.pairs()
        _, spanned = self.selection()
        episodes = [self.results[i] for i in range(spanned) if self.results[i].completed]
        lengths = [e.steps for e in episodes]
        seeds = {"candidate_seeds": [self.draw.episode_seed(0), self.draw.episode_seed(spanned - 1)],
                 "heldout_seeds": [e.seed for e in episodes]} if self.draw.public else {}
        return {
            "sha256": pairs.sha256,
            "pairs_per_offset": pairs.slice_counts(PAPER_SLICE),  # what `pair` indexes in sessions and jobs
            "heldout_episodes": len(episodes),
            **seeds,
            "solved_at_start_rejected": {str(o): sum(o in e.pairs and e.pairs[o].solved_at_start for e in episodes)
                                         for o in OFFSETS},
            "too_short": {str(o): sum(e.steps < o for e in episodes) for o in OFFSETS},
            "episode_length_range": [min(lengths), max(lengths)],
            "episode_length_mean": float(np.mean(lengths)),
            "contact_pairs_per_offset": contact_pairs_per_offset(pairs),
            "contact_slice": self.contact_report(),
        }


def _status(draw: TaskDraw) -> str:
    chosen, spanned = draw.selection()
    counts = "/".join(str(len(chosen[o])) for o in OFFSETS)
    return f"{draw.task_id}: {len(draw.results)} candidates run, pairs {counts} from the first {spanned}"


class CandidateStore(Protocol):
    """Where a task's finished candidates are kept across runs (`pair_journal`)."""

    def load(self) -> dict[int, CandidateEpisode]: ...

    def record(self, episode: CandidateEpisode) -> None: ...


def build_pairs(task_ids: list[str], action_dims: dict[str, int], workers: int | None = None,
                pairs_per_offset: int = PAIRS_PER_OFFSET,
                progress: Callable[[str], None] = lambda line: None,
                source: PairDraw = DEV_DRAW, contact_pairs_per_offset: int = CONTACT_PAIRS_PER_OFFSET,
                contact_tries: int = CONTACT_TRIES,
                stores: Mapping[str, CandidateStore] | None = None) -> dict[str, TaskDraw]:
    """Run candidate episodes of every task across `workers` processes (default: one per
    CPU) until each task has `pairs_per_offset` pairs for every offset of `source`'s split,
    each labelled by reach, and its contact slice searched (module docstring). With
    `stores`, a task starts from the candidates its store holds and records each new one
    as it finishes, so a stopped build loses at most the candidates that were running."""
    workers = workers or os.cpu_count() or 1
    stores = stores or {}
    draws = {t: TaskDraw(t, action_dims[t], pairs_per_offset, source, contact_pairs_per_offset, contact_tries)
             for t in task_ids}
    for task_id, store in stores.items():
        draws[task_id].results.update(store.load())
        if draws[task_id].results:
            progress(f"{task_id}: resuming with {len(draws[task_id].results)} journalled candidates")

    def finish(draw: TaskDraw, result: CandidateEpisode) -> None:
        draw.add(result)
        if draw.task_id in stores:
            stores[draw.task_id].record(result)
        progress(_status(draw))

    if workers == 1:
        for draw in draws.values():
            while not draw.done:
                finish(draw, run_candidate(draw.task_id, draw.hand_out(), draw.draw, draw.contact_tries))
        return draws
    context = multiprocessing.get_context("spawn")  # workers start clean: no inherited physics clients
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        running: dict[Future, TaskDraw] = {}
        while True:
            _submit(pool, draws, running, 2 * workers)
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                draw = running.pop(future)
                finish(draw, future.result())
    return draws


def _submit(pool: ProcessPoolExecutor, draws: dict[str, TaskDraw], running: dict[Future, TaskDraw],
            capacity: int) -> None:
    """Fill the pool round-robin with the next candidates of tasks that still need pairs."""
    while len(running) < capacity:
        open_draws = [d for d in draws.values() if not d.done and d.wanted() > 0]
        if not open_draws:
            return
        for draw in open_draws:
            if len(running) >= capacity:
                return
            running[pool.submit(run_candidate, draw.task_id, draw.hand_out(), draw.draw, draw.contact_tries)] = draw
