"""Confidence intervals for success rates: one definition for summaries, `cw results`,
the leaderboard's tables, plots and site.

* Per goal offset, Wilson's score interval (Wilson 1927; Brown, Cai and DasGupta 2001
  recommend it over the normal approximation): it stays inside [0, 1] and is not empty at
  0 or n successes, which matters here, where many cells read 0 of 5 or 5 of 5. The
  episodes of one offset come from different held-out episodes, so they are independent
  trials (with several planner seeds on the same pairs they are not quite, and the
  interval is then somewhat too narrow).
* Averaged over offsets, an episode-clustered bootstrap (`episode_bootstrap`). Most pairs
  share their held-out episode with a pair of another offset (86-98 % on benchmark v3),
  and a planner that fails an episode's start at offset 12 tends to fail it at 24 too: the
  offsets are paired samples, and a Wilson or normal interval on the average would treat
  them as independent and come out too narrow. So the bootstrap resamples *episodes*
  (the records' `episode`) with replacement, each carrying all of its pairs at every
  offset and every planner seed, recomputes the headline statistic (per seed the
  equal-weight mean over offsets of the success rate, then the mean over seeds, as
  `cw_client.shared.metrics` computes it) and takes the percentile interval:
  BOOTSTRAP_RESAMPLES resamples from `default_rng(BOOTSTRAP_SEED)`, so the same records
  always give the same interval. A resample in which some offset drew no pair averages
  over the offsets it did draw (only tiny slices have such resamples).

numpy only: this runs in the thin client.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

Z_95 = 1.959963984540054  # standard normal quantile at 0.975: a two-sided 95 % interval
LEVEL = 0.95
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20260601
METHOD = "episode-clustered percentile bootstrap"


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """(low, high) bounds of the success probability after `successes` of `trials`."""
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1; got {successes} of {trials}")
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    # At 0 or `trials` successes the bound is exactly 0 or 1 (rounding in centre - half could
    # put it a hair inside, and then the interval would exclude the observed rate).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def _columns(records: Sequence[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(episode index, seed, offset, success) arrays; None when a record names no episode."""
    try:
        episodes = [r["episode"] for r in records]
    except KeyError:
        return None
    if any(e is None for e in episodes):
        return None
    return (np.unique(np.asarray(episodes, dtype=np.int64), return_inverse=True)[1].ravel(),
            np.array([int(r["seed"]) for r in records]), np.array([int(r["offset"]) for r in records]),
            np.array([bool(r["success"]) for r in records], dtype=float))


def episode_bootstrap(records: Iterable[dict], *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                      level: float = LEVEL) -> tuple[float, float] | None:
    """(low, high) percentile interval of the success rate averaged over offsets (module
    docstring), resampling episodes; None when a record lacks its `episode` (records from
    before it existed: no honest interval can be drawn without it). ValueError for no
    records or a level outside (0, 1)."""
    records = list(records)
    if not records:
        raise ValueError("no episode records to draw an interval from")
    if not 0.0 < level < 1.0 or resamples < 1:
        raise ValueError(f"need 0 < level < 1 and resamples >= 1; got {level}, {resamples}")
    columns = _columns(records)
    if columns is None:
        return None
    episode, seeds, offsets, success = columns
    count = int(episode.max()) + 1
    weights = np.random.default_rng(seed).multinomial(count, np.full(count, 1.0 / count), size=resamples)
    per_seed = []
    for s in np.unique(seeds):
        rates = []
        for o in np.unique(offsets[seeds == s]):
            cell = (seeds == s) & (offsets == o)
            drawn = weights[:, episode[cell]]  # (resamples, pairs of the cell): how often each pair is drawn
            total = drawn.sum(axis=1).astype(float)
            with np.errstate(invalid="ignore", divide="ignore"):
                rates.append(np.where(total > 0, drawn @ success[cell] / total, np.nan))
        per_seed.append(_nanmean(np.stack(rates)))
    statistic = np.mean(np.stack(per_seed), axis=0)
    statistic = statistic[np.isfinite(statistic)]
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(statistic, [tail, 100.0 - tail])
    return float(low), float(high)


def _nanmean(rows: np.ndarray) -> np.ndarray:
    """Column means ignoring NaN, NaN where a column has no value (without numpy's warning)."""
    present = np.isfinite(rows)
    sums = np.where(present, rows, 0.0).sum(axis=0)
    counts = present.sum(axis=0)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def interval_block(records: Iterable[dict]) -> dict | None:
    """The bootstrap interval as a summary reports it (`overall.success_interval`), with how
    it was drawn; None where the records carry no episodes."""
    bounds = episode_bootstrap(records)
    if bounds is None:
        return None
    return {"low": bounds[0], "high": bounds[1], "level": LEVEL, "method": METHOD,
            "resamples": BOOTSTRAP_RESAMPLES, "seed": BOOTSTRAP_SEED}
