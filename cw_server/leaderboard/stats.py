"""Binomial confidence intervals for success rates.

Wilson's score interval (Wilson 1927; Brown, Cai and DasGupta 2001 recommend it over the
normal approximation): it stays inside [0, 1] and is not empty at 0 or n successes, which
matters here, where many cells read 0 of 5 or 5 of 5. The episodes of one offset are taken
as independent trials; with several planner seeds on the same pairs they are not quite,
so the interval is then somewhat too narrow.
"""
from __future__ import annotations

import math

Z_95 = 1.959963984540054  # standard normal quantile at 0.975: a two-sided 95 % interval


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """(low, high) bounds of the success probability after `successes` of `trials`."""
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1; got {successes} of {trials}")
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    return max(0.0, centre - half), min(1.0, centre + half)
