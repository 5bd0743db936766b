"""Documented seeds of the episode-disjoint training / held-out demonstration partitions.

Episode `i` of a task's training partition is generated with seed `TRAIN_SEED_BASE + i`,
of its held-out partition with `HELDOUT_SEED_BASE + i`. The seed ranges never overlap, so
no held-out initial condition can appear in anybody's training data (the benchmark's pairs
are drawn from held-out episodes). A seed whose expert episode does not complete is
skipped (and recorded as such); the next seed follows.

These are *partitions*, not splits: "split" is the benchmark pairs' word (dev/test,
cw_client.shared.vocabulary). A dataset manifest still records its partition under the key
"split", as every manifest written before did.
"""
from __future__ import annotations

from enum import StrEnum

TRAIN_SEED_BASE = 0
HELDOUT_SEED_BASE = 1_000_000


class Partition(StrEnum):
    TRAIN = "train"
    HELDOUT = "heldout"


def episode_seed(partition: Partition, index: int) -> int:
    """Seed of the `index`-th candidate episode of a partition (index >= 0)."""
    if index < 0 or index >= HELDOUT_SEED_BASE - TRAIN_SEED_BASE:
        raise ValueError(f"episode index out of range: {index}")
    base = TRAIN_SEED_BASE if partition is Partition.TRAIN else HELDOUT_SEED_BASE
    return base + index
