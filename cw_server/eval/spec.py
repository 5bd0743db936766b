"""What an evaluation plays: task, goal offsets, pairs per offset, planner seeds and how.

Kept apart from the evaluation itself (evaluation.py, which needs torch) so that the
server's socket loop can validate a submission's spec and queue it without importing any
model code.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from cw_server.data.pairs import (
    BENCHMARK_DIR,
    MANIFEST_PATH,
    OFFSETS,
    PAIR_SLICES,
    PAPER_SLICE,
    Pair,
    load_pairs,
    read_manifest,
)
from cw_server.planning.precision import ROLLOUT_PRECISIONS


@dataclass(frozen=True)
class EvaluationSpec:
    """What is evaluated: the pairs (offsets x first `pairs_per_offset` of the `pair_slice`,
    None = all: the paper-protocol slice, or the `contact` slice of pairs the reach oracle
    fails, `cw_server.data.pairs`), the planner seeds, and how (lockstep environments,
    torch threads, rollout precision)."""

    task: str
    offsets: tuple[int, ...] = OFFSETS
    pairs_per_offset: int | None = None
    seeds: tuple[int, ...] = (0,)
    envs: int = 4
    threads: int = 2
    rollout_precision: str = "float32"
    name: str | None = None
    benchmark: str | None = None  # folder of the pairs (`serve --benchmark`); None: the shipped dev split
    pair_slice: str = PAPER_SLICE

    def __post_init__(self) -> None:
        object.__setattr__(self, "offsets", tuple(int(o) for o in self.offsets))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        problems = [
            (not self.offsets or any(o not in OFFSETS for o in self.offsets)
             or len(set(self.offsets)) != len(self.offsets),
             f"offsets must be distinct values of {OFFSETS}"),
            (self.pairs_per_offset is not None and self.pairs_per_offset < 1, "pairs_per_offset must be >= 1 or None"),
            (not self.seeds or any(s < 0 for s in self.seeds) or len(set(self.seeds)) != len(self.seeds),
             "seeds must be distinct non-negative ints"),
            (self.envs < 1, "envs must be >= 1"),
            (self.threads < 1, "threads must be >= 1"),
            (self.rollout_precision not in ROLLOUT_PRECISIONS,
             f"rollout_precision must be one of {ROLLOUT_PRECISIONS}"),
            (self.pair_slice not in PAIR_SLICES, f"pair_slice must be one of {PAIR_SLICES}"),
        ]
        for bad, message in problems:
            if bad:
                raise ValueError(f"{message}; got {self}")

    def to_dict(self) -> dict:
        """The spec's fields; `pair_slice` only when it is not the paper slice, so that every
        spec written before slices existed keeps its digest (job ids, resumable folders)."""
        fields = asdict(self)
        if self.pair_slice == PAPER_SLICE:
            del fields["pair_slice"]
        return fields

    @property
    def directory(self) -> Path:
        return BENCHMARK_DIR if self.benchmark is None else Path(self.benchmark)

    def pairs(self) -> list[Pair]:
        """The selected pairs, offset by offset, each offset's first N of the slice in file
        order (a file without a contact slice gives none for it: ValueError)."""
        pairs = load_pairs(self.task, self.directory)
        chosen = [p for offset in self.offsets
                  for p in pairs.with_offset(offset, self.pair_slice)[:self.pairs_per_offset]]
        if not chosen:
            raise ValueError(f"the {self.task} pairs in {self.directory} have no {self.pair_slice!r} slice "
                             f"(pair files from before benchmark v4 hold the paper slice only)")
        return chosen

    def chunks(self) -> list[tuple[int, list[Pair]]]:
        """(planner seed, lockstep batch of pairs) units, in the order they are played."""
        pairs = self.pairs()
        return [(seed, pairs[i:i + self.envs]) for seed in self.seeds for i in range(0, len(pairs), self.envs)]



def full_slice(task: str, pairs: dict, directory: Path = BENCHMARK_DIR) -> bool:
    """True when `pairs` ({offset: wire pair indices}, as a summary's `benchmark.pairs`) is
    every pair of every goal offset of one slice of the task in the split at `directory`:
    the paper slice (wire indices 0..n-1 per offset) or the contact slice (the n..n+m-1
    that follow it, cw_server.data.pairs). Only complete slices enter the main tables."""
    manifest = read_manifest(directory / MANIFEST_PATH.name)["tasks"][task]
    paper = {str(o): int(manifest["pairs_per_offset"][str(o)]) for o in OFFSETS}
    contact = manifest.get("contact_slice", {}).get("pairs_per_offset")
    played = {str(o): sorted(int(i) for i in v) for o, v in pairs.items()}
    if set(played) != set(paper):
        return False
    if all(played[o] == list(range(paper[o])) for o in paper):
        return True
    return contact is not None and all(played[o] == list(range(paper[o], paper[o] + int(contact[o])))
                                       for o in paper)
