"""The standard metrics: hand-made records with known answers."""
from __future__ import annotations

import pytest

from cw_client.shared.metrics import ERROR_FIELDS, summarise_episodes, table


def record(seed: int, offset: int, pair: int, success: bool, steps: int, error: float, cost=None, *,
           initial: float = 0.05, hard: bool = True, sim_fault: str | None = None) -> dict:
    return {"task": "insertion_usb", "pair": pair, "offset": offset, "budget": 15, "seed": seed, "steps": steps,
            "success": success, "initial_errors": {k: initial for k in ERROR_FIELDS},
            "final_errors": {k: error for k in ERROR_FIELDS}, "hard": hard, "sim_fault": sim_fault,
            "planning_cost": cost}


def summary(records):
    return summarise_episodes(records, submission={"kind": "stream", "name": "t"}, benchmark={"version": "v"})


def test_rates_are_per_seed_then_mean_and_std_over_seeds_and_offsets_weigh_equally():
    records = [
        # seed 0: offset 12 solves 2 of 2, offset 24 solves 0 of 2
        record(0, 12, 0, True, 4, 0.0, 1.0), record(0, 12, 1, True, 6, 0.0, 3.0),
        record(0, 24, 0, False, 30, 0.2, 5.0), record(0, 24, 1, False, 30, 0.4, 7.0),
        # seed 1: offset 12 solves 1 of 2, offset 24 solves 1 of 2
        record(1, 12, 0, True, 8, 0.0, 1.0), record(1, 12, 1, False, 15, 0.1, 1.0),
        record(1, 24, 0, True, 10, 0.0, 1.0), record(1, 24, 1, False, 30, 0.3, 1.0),
    ]
    s = summary(records)
    assert s["seeds"] == [0, 1]
    assert s["per_offset"]["12"]["success_rate"] == {"mean": 0.75, "std": 0.25}
    assert s["per_offset"]["24"]["success_rate"] == {"mean": 0.25, "std": 0.25}
    assert s["per_offset"]["12"]["pairs"] == 2
    # steps to success: solved pairs only; seed 0 -> 5, seed 1 -> 8
    assert s["per_offset"]["12"]["steps_to_success"] == {"mean": 6.5, "std": 1.5}
    # seed 0 has no solved pair at offset 24: that seed has no value, not a zero
    assert s["per_offset"]["24"]["steps_to_success"] == {"mean": 10.0, "std": 0.0}
    assert s["per_offset"]["24"]["object_position_m"]["mean"] == pytest.approx((0.3 + 0.15) / 2)
    assert s["per_offset"]["24"]["planning_cost"]["mean"] == pytest.approx((6.0 + 1.0) / 2)
    # overall: equal weight per offset within a seed (0.5 and 0.5), then over seeds
    assert s["overall"]["success_rate"] == {"mean": 0.5, "std": 0.0}
    assert [p["success_rate"] for p in s["per_seed"]] == [0.5, 0.5]
    assert len(s["episodes"]) == 8 and "offset" in table(s)


def test_a_different_policy_gives_different_metrics():
    good = summary([record(0, 12, p, True, 3, 0.0) for p in range(4)])
    bad = summary([record(0, 12, p, p == 0, 15, 0.1) for p in range(4)])
    assert good["overall"]["success_rate"]["mean"] == 1.0
    assert bad["overall"]["success_rate"]["mean"] == 0.25


def test_records_missing_fields_or_none_are_refused():
    with pytest.raises(ValueError, match="no episode records"):
        summary([])
    broken = record(0, 12, 0, True, 3, 0.0)
    del broken["final_errors"]
    with pytest.raises(ValueError, match="final_errors"):
        summary([broken])


def test_medians_beside_means_and_initial_errors_beside_final_ones():
    # one lost object (1 m) drags the mean, not the median
    records = [record(0, 12, p, False, 15, error, initial=initial)
               for p, (error, initial) in enumerate([(0.01, 0.03), (0.02, 0.04), (1.0, 0.05)])]
    cell = summary(records)["per_offset"]["12"]
    assert cell["object_position_m"]["mean"] == pytest.approx(1.03 / 3)
    assert cell["object_position_m_median"]["mean"] == pytest.approx(0.02)
    assert cell["initial_object_position_m"]["mean"] == pytest.approx(0.04)
    assert cell["initial_ee_orientation_deg_median"]["mean"] == pytest.approx(0.04)


def test_hard_pairs_have_their_own_success_rate_beside_the_headline():
    records = [record(0, 12, 0, True, 1, 0.0, hard=False), record(0, 12, 1, True, 1, 0.0, hard=False),
               record(0, 12, 2, True, 9, 0.0, hard=True), record(0, 12, 3, False, 15, 0.1, hard=True),
               record(0, 24, 0, True, 2, 0.0, hard=False)]
    s = summary(records)
    assert s["per_offset"]["12"]["success_rate"]["mean"] == 0.75
    assert s["per_offset"]["12"]["hard_success_rate"]["mean"] == 0.5
    assert s["per_offset"]["12"]["hard_pairs"] == 2
    assert s["per_offset"]["12"]["steps_to_success_median"]["mean"] == 1.0
    # offset 24 has no hard pair: no value there, and the overall rate is offset 12's
    assert s["per_offset"]["24"]["hard_success_rate"]["mean"] is None and s["per_offset"]["24"]["hard_pairs"] == 0
    assert s["overall"]["hard_success_rate"]["mean"] == 0.5 and s["overall"]["hard_pairs"] == 2
    assert "50.0% (2)" in table(s).splitlines()[2]


def test_a_simulator_fault_is_a_counted_failure_kept_out_of_the_error_statistics():
    records = [record(0, 12, 0, True, 3, 0.0), record(0, 12, 1, False, 15, 0.02),
               record(0, 12, 2, False, 4, 52.0, sim_fault="body 5 moves at 90.0 m/s (limit 10)")]
    s = summary(records)
    cell = s["per_offset"]["12"]
    assert cell["success_rate"]["mean"] == pytest.approx(1 / 3)
    assert cell["sim_faults"] == 1 and s["overall"]["sim_faults"] == 1
    assert cell["object_position_m"]["mean"] == pytest.approx(0.01)  # the 52 m episode is not averaged in
    assert table(s).splitlines()[2].split()[-1] == "1"
    everything_faulted = summary([record(0, 12, 0, False, 4, 52.0, sim_fault="non-finite state of body 5")])
    assert everything_faulted["per_offset"]["12"]["object_position_m"]["mean"] is None
    assert "-" in table(everything_faulted)

