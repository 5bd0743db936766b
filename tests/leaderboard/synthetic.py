"""Leaderboard entries from made-up episode records, scored by the real metrics code."""
from __future__ import annotations

from cw_client.shared.metrics import ERROR_FIELDS, summarise_episodes
from cw_server.eval.store import JobRecord, ResultStore, Submission
from cw_server.leaderboard.entries import Entry

ERRORS = dict.fromkeys(ERROR_FIELDS, 0.05)


def summary(name: str, task: str, solved: dict[int, int], *, pairs: int = 4, kind: str = "checkpoint",
            split: str = "dev", version: str = "cw-bench-2-test", labelled: bool = False,
            hard: dict[int, int] | None = None, planner: dict | None = None) -> dict:
    """The metrics summary of a run that solved solved[offset] of `pairs` pairs at each
    offset (the first ones), offsets in the order given (the order they were played in).
    Odd pairs are hard; `hard[offset]` of them solved instead, when given. `labelled`: records
    as benchmark v4 pairs make them, naming their held-out episode (pair p of every offset
    from episode p) and their contact label (every third pair); otherwise as older pair
    files make them, without either."""
    def success(offset: int, p: int) -> bool:
        if hard is not None and p % 2 == 1:
            return p // 2 < hard[offset]
        return p < solved[offset]

    records: list[dict] = [
        {"task": task, "pair": p, "offset": offset, "budget": offset + offset // 4, "seed": 0,
         "steps": 3 if success(offset, p) else offset, "success": success(offset, p), "initial_errors": ERRORS,
         "final_errors": ERRORS, "hard": p % 2 == 1, "sim_fault": None, "planning_cost": 1.0, "actions": [],
         **({"episode": p, "contact": p % 3 == 0} if labelled else {})}
        for offset in solved for p in range(pairs)]
    made = summarise_episodes(records, submission={"kind": kind, "name": name},
                              benchmark={"version": version, "task": task, "offsets": list(solved),
                                         "pairs_per_offset": pairs, "split": split,
                                         "pairs": {str(o): list(range(pairs)) for o in solved}})
    if planner is not None:
        made["planner"] = planner
    return made


def entry(entry_id: str, task: str, modalities: tuple[str, ...], solved: dict[int, int], *, pairs: int = 4,
          name: str | None = None, kind: str = "checkpoint", split: str = "dev", version: str = "cw-bench-2-test",
          finished: str = "2026-12-18T10:00:00+00:00", labelled: bool = False, full: bool = False,
          family: str | None = None, planner: dict | None = None) -> Entry:
    """An entry as the store would give it; `full`: as the store marks a job that played
    every pair of its split (here a made-up split of `pairs` pairs per offset)."""
    made = summary(name or entry_id, task, solved, pairs=pairs, kind=kind, split=split, version=version,
                   labelled=labelled, planner=planner)
    return Entry.from_summary(made, entry_id=entry_id, modalities=modalities, finished=finished, full=full,
                              family=family)


def record(store: ResultStore, job_id: str, task: str, solved: dict[int, int], *, pairs: int = 4,
           hard: dict[int, int] | None = None, kind: str = "checkpoint", split: str = "dev",
           version: str = "cw-bench-2-x", modalities: tuple[str, ...] = (), name: str | None = None,
           finished: str = "2026-12-18T10:05:00+00:00", full: bool = False, family: str | None = None,
           planner: dict | None = None) -> None:
    """A finished job in a real results store: `solved[offset]` of `pairs` pairs, offsets in
    play order (see `summary`), submitted under `name` (default: the job id)."""
    name = name or job_id
    made = summary(name, task, solved, pairs=pairs, kind=kind, split=split, version=version, hard=hard,
                   planner=planner)
    job = JobRecord(id=job_id, task=task, benchmark_version=version, offsets=tuple(solved),
                    pairs=made["benchmark"]["pairs"], seeds=(0,), full=full, pairs_per_offset=pairs, split=split,
                    planner=planner or {})
    store.record_result(job, Submission(kind=kind, name=name, modalities=modalities, family=family), made,
                        created="2026-12-18T10:00:00+00:00", finished=finished)
