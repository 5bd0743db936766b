"""The standardised ContactWorld metrics: episode records -> metrics summary.

Checkpoint jobs on the server and action-stream runs in a client (`cw play`) both score
with this one function, so the same episodes always give the same numbers. It is pure
numpy on plain dicts (the episode records of docs/protocol.md, section 6), which is why it
lives in the thin client: the server imports it, never the other way round.

Beside the paper's headline success rate it reports the success rate on hard pairs (the
record's `hard` flag, set by the server: an initial error above twice its tolerance), so
that skill on pairs that need it is visible, and the success rate on *contact* pairs (the
record's `contact` flag: the privileged `reach` oracle, which drives the hand straight to
the goal pose, fails the pair), so that a reaching score is told apart from a contact
score; a record without the flag (a pair file from before the label) counts as unknown,
and its counts and rates read None, never 0; medians beside the means of the errors,
because a few lost objects dominate a mean; and the initial errors beside the final ones.
An episode that a simulator fault ended (`sim_fault`) is a failure in every success rate,
is counted (`sim_faults`), and is left out of the error statistics rather than averaged in.
The success rate averaged over offsets carries an episode-clustered bootstrap interval
(`overall.success_interval`, `cw_client.shared.intervals`): pairs of different offsets share
held-out episodes, so they are resampled together.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, cast

import numpy as np

from cw_client.shared.intervals import interval_block

FORMAT = "contactworld-metrics/1"
ERROR_FIELDS = ("object_position_m", "object_orientation_deg", "ee_position_m", "ee_orientation_deg")
RECORD_FIELDS = ("task", "pair", "offset", "budget", "seed", "steps", "success", "initial_errors", "final_errors",
                 "hard", "sim_fault")


def _mean_std(values: Sequence[float | None]) -> dict[str, float | None]:
    """Mean and population std over seeds, ignoring seeds without a value (None)."""
    present = [float(v) for v in values if v is not None]
    if not present:
        return {"mean": None, "std": None}
    return {"mean": float(np.mean(present)), "std": float(np.std(present))}


def _check(record: dict) -> None:
    missing = [k for k in RECORD_FIELDS if k not in record]
    if missing:
        raise ValueError(f"episode record lacks {missing}: {sorted(record)}")


def _statistic(function, values: list[float]) -> float | None:
    return float(function(values)) if values else None


def _offset_values(records: list[dict]) -> dict[str, float | None]:
    """One seed's numbers for one offset: rates, means and medians over its pairs."""
    solved = [r for r in records if r["success"]]
    hard = [r for r in records if r["hard"]]
    contact = [r for r in records if r.get("contact")]
    steps = [r["steps"] for r in solved]
    values: dict[str, float | None] = {
        "success_rate": len(solved) / len(records),
        "hard_success_rate": sum(r["success"] for r in hard) / len(hard) if hard else None,
        "contact_success_rate": sum(r["success"] for r in contact) / len(contact) if contact else None,
        "steps_to_success": _statistic(np.mean, steps),
        "steps_to_success_median": _statistic(np.median, steps),
    }
    physical = [r for r in records if r["sim_fault"] is None]
    for key in ERROR_FIELDS:
        for prefix, errors in (("", "final_errors"), ("initial_", "initial_errors")):
            column = [r[errors][key] for r in physical]
            values[prefix + key] = _statistic(np.mean, column)
            values[prefix + key + "_median"] = _statistic(np.median, column)
    costs = [r["planning_cost"] for r in records if r.get("planning_cost") is not None]
    values["planning_cost"] = float(np.mean(costs)) if costs else None
    return values


def _contact_pairs(records: list[dict]) -> int | None:
    """Distinct (offset, pair) labelled contact; None when any record is unlabelled."""
    if any(r.get("contact") is None for r in records):
        return None
    return len({(r["offset"], r["pair"]) for r in records if r["contact"]})


def summarise_episodes(records: Iterable[dict], *, submission: dict, benchmark: dict) -> dict[str, Any]:
    """The metrics summary of docs/protocol.md section 6 (without `provenance`, which the
    caller adds because only it knows what ran). `records` may cover several seeds; each
    (seed, offset) cell is averaged over its pairs, then mean and std are taken over seeds,
    and `overall` weighs every offset equally, as the paper reports."""
    records = list(records)
    if not records:
        raise ValueError("no episode records to summarise")
    for record in records:
        _check(record)
    seeds = sorted({int(r["seed"]) for r in records})
    offsets = sorted({int(r["offset"]) for r in records})
    cells = {(s, o): _offset_values([r for r in records if r["seed"] == s and r["offset"] == o])
             for s in seeds for o in offsets
             if any(r["seed"] == s and r["offset"] == o for r in records)}
    fields = list(next(iter(cells.values())))
    per_offset: dict[str, dict[str, Any]] = {}
    for offset in offsets:
        by_seed = [cells[(s, offset)] for s in seeds if (s, offset) in cells]
        here = [r for r in records if r["offset"] == offset]
        per_offset[str(offset)] = {"pairs": len({r["pair"] for r in here}),
                                   "hard_pairs": len({r["pair"] for r in here if r["hard"]}),
                                   "contact_pairs": _contact_pairs(here),
                                   "sim_faults": sum(r["sim_fault"] is not None for r in here),
                                   **{f: _mean_std([c[f] for c in by_seed]) for f in fields}}
    per_seed = []
    for seed in seeds:
        seed_cells = {o: cells[(seed, o)] for o in offsets if (seed, o) in cells}
        rates = [cast(float, c["success_rate"]) for c in seed_cells.values()]  # never None: pairs > 0
        per_seed.append({"seed": seed, "success_rate": float(np.mean(rates)),
                         "per_offset": {str(o): c for o, c in seed_cells.items()}})
    overall: dict[str, Any] = {key: sum(v[key] for v in per_offset.values())
                               for key in ("pairs", "hard_pairs", "sim_faults")}
    overall["contact_pairs"] = _contact_pairs(records)
    for field in fields:
        # per seed: the equal-weight mean over offsets, then mean and std over seeds
        seed_means = []
        for seed in seeds:
            values = [cells[(seed, o)][field] for o in offsets if (seed, o) in cells]
            present = [v for v in values if v is not None]
            seed_means.append(float(np.mean(present)) if present else None)
        overall[field] = _mean_std(seed_means)
    overall["success_interval"] = interval_block(records)
    return {
        "format": FORMAT,
        "submission": dict(submission),
        "benchmark": dict(benchmark),
        "seeds": seeds,
        "per_offset": per_offset,
        "overall": overall,
        "per_seed": per_seed,
        "episodes": records,
    }


TABLE_ERRORS = (("obj pos cm", "object_position_m", 100.0), ("obj rot deg", "object_orientation_deg", 1.0),
                ("ee pos cm", "ee_position_m", 100.0))


def table(summary: dict) -> str:
    """A plain-text table of a summary: one row per offset plus the average. Success is the
    headline rate (± std over seeds), then the rates on hard and on contact pairs (their
    counts in brackets, "-" where unknown); the average row adds the episode-clustered
    95 % bootstrap interval; errors read `initial -> final`, each as mean/median over the
    pairs."""
    def pair_of(cell: dict, key: str, scale: float) -> str:
        mean, median = cell[key]["mean"], cell[key + "_median"]["mean"]
        return "-" if mean is None else f"{scale * mean:.1f}/{scale * median:.1f}"

    def rate_text(rate: float | None, count: int | None) -> str:
        return f"{'-' if rate is None else f'{100 * rate:.1f}%'} ({'-' if count is None else count})"

    def row(name: str, cell: dict) -> str:
        rate = cell["success_rate"]
        steps, steps_median = cell["steps_to_success"]["mean"], cell["steps_to_success_median"]["mean"]
        hard_text = rate_text(cell["hard_success_rate"]["mean"], cell["hard_pairs"])
        contact = cell.get("contact_success_rate", {"mean": None})["mean"]
        contact_text = rate_text(contact, cell.get("contact_pairs"))
        steps_text = "-" if steps is None else f"{steps:.1f}/{steps_median:.1f}"
        errors = "".join(f" {pair_of(cell, 'initial_' + key, scale) + ' -> ' + pair_of(cell, key, scale):>23}"
                         for _, key, scale in TABLE_ERRORS)
        bounds = cell.get("success_interval")
        interval = "" if bounds is None else f"{100 * bounds['low']:.1f}-{100 * bounds['high']:.1f}%"
        return (f"{name:>7} {cell['pairs']:>5} {100 * rate['mean']:>7.1f} ± {100 * rate['std']:>3.1f}% "
                f"{interval:>11} {hard_text:>13} {contact_text:>13} {steps_text:>10}{errors} {cell['sim_faults']:>6}")

    head = (f"{'offset':>7} {'pairs':>5} {'success':>14} {'95% CI':>11} {'hard (pairs)':>13} "
            f"{'contact (pairs)':>13} {'steps':>10}"
            + "".join(f" {label + ' in -> out':>23}" for label, _, _ in TABLE_ERRORS) + f" {'faults':>6}")
    rows = [head, f"{'':>7} {'':>5} {'':>14} {'':>11} {'':>13} {'':>13} {'mean/med':>10}"
            + f" {'mean/med -> mean/med':>23}" * 3]
    for offset, cell in summary["per_offset"].items():
        rows.append(row(offset, cell))
    rows.append(row("all", summary["overall"]))
    return "\n".join(rows)

