"""Wilson intervals against values worked out by hand (and published tables), and the
episode-clustered bootstrap against a recomputation and known clustering."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cw_client.shared.intervals import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, Z_95, episode_bootstrap, wilson_interval


def test_three_of_ten_matches_the_published_interval():
    # Brown, Cai & DasGupta (2001) and any statistics table: 3/10 at 95 % -> [0.1078, 0.6032]
    low, high = wilson_interval(3, 10)
    assert low == pytest.approx(0.1078, abs=1e-4) and high == pytest.approx(0.6032, abs=1e-4)


def test_all_or_nothing_of_one_episode_by_hand():
    z2 = 1.959963984540054 ** 2
    # k = 0: the centre z2 / (2 (n + z2)) minus a half width of the same size -> low 0, high z2 / (n + z2)
    assert wilson_interval(0, 1) == pytest.approx((0.0, z2 / (1 + z2)))
    # k = n = 1: the mirror image
    assert wilson_interval(1, 1) == pytest.approx((1 / (1 + z2), 1.0))
    low, high = wilson_interval(5, 5)
    assert high == 1.0 and low == pytest.approx(5 / (5 + z2))


def test_all_or_nothing_bounds_are_exact_at_every_count():
    # rounding in centre - half used to leave low = 3e-17 at 0 of 7 (and high 1 - 1e-16 at 10
    # of 10): an interval that excludes the observed rate, which the site's plots refused
    for trials in range(1, 300):
        assert wilson_interval(0, trials)[0] == 0.0
        assert wilson_interval(trials, trials)[1] == 1.0


def test_half_of_a_hundred_by_hand():
    # centre 0.5; half width z / (1 + z2/n) * sqrt(p (1 - p) / n + z2 / (4 n^2)) = 0.09617
    z = 1.959963984540054
    half = z / (1 + z * z / 100) * math.sqrt(0.25 / 100 + z * z / 40000)
    low, high = wilson_interval(50, 100)
    assert (low, high) == pytest.approx((0.5 - half, 0.5 + half))
    assert (low, high) == pytest.approx((0.4038, 0.5962), abs=1e-4)


@pytest.mark.parametrize("successes, trials", [(-1, 3), (4, 3), (0, 0)])
def test_impossible_counts_are_refused(successes, trials):
    with pytest.raises(ValueError):
        wilson_interval(successes, trials)


OFFSETS4 = (12, 24, 36, 48)


def _records(outcome, episodes: int = 40, seeds=(0,)) -> list[dict]:
    """One record per (seed, offset, episode): pair e of every offset drawn from episode e."""
    return [{"seed": s, "offset": o, "pair": e, "episode": e, "success": bool(outcome(e, k, s))}
            for s in seeds for k, o in enumerate(OFFSETS4) for e in range(episodes)]


def _naive_bootstrap(records: list[dict], resamples: int, seed: int) -> tuple[float, float]:
    """Resample episodes with replacement, loop by loop, and recompute the headline rate (per
    seed the mean over offsets of the offset's success rate, then the mean over seeds)."""
    rng = np.random.default_rng(seed)
    episodes = sorted({r["episode"] for r in records})
    by_episode = {e: [r for r in records if r["episode"] == e] for e in episodes}
    values = []
    for _ in range(resamples):
        drawn = [r for e in rng.choice(episodes, size=len(episodes)) for r in by_episode[int(e)]]
        per_seed = []
        for s in sorted({r["seed"] for r in drawn}):
            rates = [np.mean([r["success"] for r in drawn if r["seed"] == s and r["offset"] == o])
                     for o in OFFSETS4 if any(r["seed"] == s and r["offset"] == o for r in drawn)]
            per_seed.append(np.mean(rates))
        values.append(np.mean(per_seed))
    return tuple(np.percentile(values, [2.5, 97.5]))


def test_the_bootstrap_matches_a_naive_recomputation():
    outcome = lambda e, k, s: (e * 7 + k * 3 + s) % 5 < 2 + (e % 2)  # noqa: E731  mixed, episode-dependent
    records = _records(outcome, episodes=30, seeds=(0, 1))
    low, high = episode_bootstrap(records)
    naive_low, naive_high = _naive_bootstrap(records, 3000, seed=7)
    assert low == pytest.approx(naive_low, abs=0.02) and high == pytest.approx(naive_high, abs=0.02)
    assert episode_bootstrap(records) == (low, high)  # seeded: the same records, the same interval


def test_offsets_that_share_episodes_widen_the_interval():
    """Perfectly correlated offsets (an episode solved at one offset is solved at all) give
    the interval of 40 samples, about 2 x 1.96 x sqrt(p (1 - p) / 40); the same per-offset
    rates with outcomes spread over the episodes (every episode solved at exactly two
    offsets) leave almost nothing to resample."""
    correlated = _records(lambda e, k, s: e < 20)
    spread = _records(lambda e, k, s: (e + 10 * k) % 40 < 20)
    for records in (correlated, spread):
        per_offset = [np.mean([r["success"] for r in records if r["offset"] == o]) for o in OFFSETS4]
        assert per_offset == [0.5] * 4
    width = {name: np.subtract(*episode_bootstrap(records)[::-1])
             for name, records in (("correlated", correlated), ("spread", spread))}
    assert width["correlated"] == pytest.approx(2 * Z_95 * math.sqrt(0.25 / 40), rel=0.15)
    assert width["correlated"] > 3 * width["spread"]
    # a Wilson interval over the 160 episodes as if independent: too narrow for the correlated case
    low, high = wilson_interval(80, 160)
    assert high - low < 0.6 * width["correlated"]


def test_records_without_their_episode_get_no_interval_and_bad_input_is_refused():
    records = _records(lambda e, k, s: e < 3, episodes=5)
    assert episode_bootstrap([{k: v for k, v in r.items() if k != "episode"} for r in records]) is None
    assert episode_bootstrap([{**r, "episode": None} for r in records]) is None
    with pytest.raises(ValueError, match="no episode records"):
        episode_bootstrap([])
    with pytest.raises(ValueError, match="level"):
        episode_bootstrap(records, level=1.5)
    assert episode_bootstrap(_records(lambda e, k, s: True, episodes=3)) == (1.0, 1.0)


def test_the_summary_carries_the_interval_of_its_records():
    from cw_client.shared.metrics import ERROR_FIELDS, summarise_episodes

    errors = dict.fromkeys(ERROR_FIELDS, 0.01)
    records = [{**r, "task": "t", "budget": 15, "steps": 3, "initial_errors": errors, "final_errors": errors,
                "hard": False, "contact": r["episode"] % 2 == 0, "sim_fault": None}
               for r in _records(lambda e, k, s: e % 3 == 0, episodes=12)]
    summary = summarise_episodes(records, submission={}, benchmark={})
    interval = summary["overall"]["success_interval"]
    assert (interval["low"], interval["high"]) == episode_bootstrap(records)
    assert interval["resamples"] == BOOTSTRAP_RESAMPLES and interval["seed"] == BOOTSTRAP_SEED
    assert summary["overall"]["contact_pairs"] == 4 * 6 and summary["per_offset"]["12"]["contact_pairs"] == 6
    solved_contact = [r["success"] for r in records if r["contact"]]
    assert summary["overall"]["contact_success_rate"]["mean"] == pytest.approx(np.mean(solved_contact))
    unlabelled = summarise_episodes([{k: v for k, v in r.items() if k != "contact"} for r in records],
                                    submission={}, benchmark={})
    assert unlabelled["overall"]["contact_pairs"] is None  # unknown, not zero
    assert unlabelled["overall"]["contact_success_rate"]["mean"] is None
