"""The paper's tables from entries: the numbers are the metrics', and only entries on
complete splits meet in a main table."""
from __future__ import annotations

import csv
import dataclasses
import io

import pytest

from cw_client.shared.modalities import POINTCLOUD, WRIST, tactile_depth_key, tactile_force_field_key
from cw_server.leaderboard import tables
from cw_server.leaderboard.board import main_boards, ranked_boards
from cw_server.leaderboard.entries import POLICY, column_of
from tests.leaderboard.synthetic import entry

FF, DEPTH = tactile_force_field_key("right"), tactile_depth_key("right")
PC_FF, PC = (POINTCLOUD, FF), (POINTCLOUD,)


@pytest.fixture
def entries():
    return [
        entry("a", "insertion_usb", PC_FF, {12: 2, 24: 1}, full=True),  # 50 %, 25 % -> 37.5
        entry("b", "insertion_usb", PC, {12: 0, 24: 1}, full=True),  # 0 %, 25 % -> 12.5
        entry("c", "insertion_peg", PC_FF, {12: 4, 24: 3}, full=True),  # 100 %, 75 % -> 87.5
        entry("c-worse", "insertion_peg", PC_FF, {12: 1, 24: 0}, full=True),  # same column and task: not the cell
        entry("w", "screwing_nut", (WRIST, DEPTH), {12: 1, 24: 0}, full=True),  # 25 %, 0 % -> 12.5
        entry("zero", "insertion_usb", (), {12: 0, 24: 0}, kind="baseline", full=True),
        entry("small", "insertion_usb", PC_FF, {12: 2, 24: 2}, pairs=2),  # a partial slice: 100 %
        entry("test-split", "insertion_usb", PC_FF, {12: 1, 24: 1}, split="test", full=True),
    ]


def main(entries):
    return main_boards(ranked_boards(entries))


def test_a_main_board_holds_only_entries_on_complete_splits_one_per_split(entries):
    dev, test = main(entries)
    assert (dev.split, test.split) == ("dev", "test")
    assert sorted(e.id for e in dev.entries) == ["a", "b", "c", "c-worse", "w", "zero"]
    assert [e.id for e in test.entries] == ["test-split"]  # "small" played 2 pairs: in no main table
    assert dev.tasks == ("insertion_usb", "insertion_peg", "screwing_nut")  # the registry's order
    partial = [b for b in ranked_boards(entries) if not b.full]
    assert [[e.id for e in b.entries] for b in partial] == [["small"]]  # ranked on a board of its own


def test_main_table_cells_are_the_entries_success_averaged_over_offsets(entries):
    board = main(entries)[0]
    table = tables.main_table(board)
    labels = [c.label for c in table.columns]
    assert labels == ["Wrist+Depth", "PointCloud Only", "PointCloud+FF", "zero"]  # the paper's order, then baselines
    rows = {row.labels[1]: row for row in table.rows}
    assert list(rows) == ["insertion_usb", "insertion_peg", "screwing_nut", ""]  # by category, then the average
    assert rows["insertion_usb"].labels[0] == "Insertion" and rows["insertion_peg"].labels[0] == ""
    assert rows["insertion_usb"].values == pytest.approx((None, 0.125, 0.375, 0.0))
    assert rows["insertion_peg"].values == pytest.approx((None, None, 0.875, None))  # the better of c and c-worse
    assert rows["insertion_usb"].bold == {2}  # best modality combination; baselines are not ranked
    assert rows["insertion_peg"].bold == set()  # one combination scored: nothing to stand out from
    average = table.rows[-1]
    assert average.labels == ("Average", "") and average.values == pytest.approx((0.125, 0.125, 0.625, 0.0))
    assert "PointCloud Only (1 of 3)" in table.note

    markdown = tables.to_markdown(table)
    assert "| Insertion | insertion_usb | - | 12.5 | **37.5** | 0.0 |" in markdown
    assert "| Average |  | 12.5 | 12.5 | **62.5** | 0.0 |" in markdown
    parsed = list(csv.reader(io.StringIO(tables.to_csv(table))))
    assert parsed[0] == ["Category", "Task"] + [f"{c} success %{s}" for c in labels for s in ("", " low", " high")]
    assert parsed[1][:2] == ["Insertion", "insertion_usb"] and parsed[1][2] == ""
    assert [float(v) for v in parsed[1][5::3]] == pytest.approx([12.5, 37.5, 0.0])
    assert set(parsed[1][3::3] + parsed[1][4::3]) == {""}  # records without episodes: no interval
    latex = tables.to_latex(table)
    assert r"Insertion & insertion\_usb & - & 12.5 & \textbf{37.5} & 0.0 \\" in latex
    assert r"\multicolumn{1}{c}{Wrist View}" in latex and r"\multicolumn{2}{c}{PointCloud}" in latex
    assert latex.count(r"\midrule") == 3  # under the header, before screwing and before the average
    fragment = tables.to_html(table)
    assert "<td><strong>37.5</strong></td>" in fragment and "insertion_usb" in fragment


def test_long_horizon_table_averages_each_offset_over_the_columns_tasks(entries):
    table = tables.long_horizon_table(main(entries)[0])
    assert [row.labels for row in table.rows] == [("12",), ("24",)]
    assert table.rows[0].values == pytest.approx((0.25, 0.0, 0.75, 0.0))  # PC+FF: (50 + 100) / 2
    assert table.rows[1].values == pytest.approx((0.0, 0.25, 0.5, 0.0))  # PC+FF: (25 + 75) / 2
    assert "| 24 | 0.0 | 25.0 | **50.0** | 0.0 |" in tables.to_markdown(table)


def test_a_policy_is_a_column_of_its_own_apart_from_the_planners(entries):
    servo = entry("servo", "insertion_usb", PC, {12: 4, 24: 4}, kind="stream", full=True)
    board = main([*entries, servo])[0]
    policy = next(c for c in board.columns if c.role == POLICY)
    assert policy.label == "servo (policy)" and board.cell("insertion_usb", policy) is servo
    pc_only = next(c for c in board.columns if c.label == "PointCloud Only")
    assert board.cell("insertion_usb", pc_only).id == "b"  # not the policy, though it sees the point cloud
    assert [c.label for c in board.columns][-2:] == ["zero", "servo (policy)"]  # baselines, then policies
    table = tables.main_table(board)
    usb = table.rows[0]
    assert usb.values[-1] == 1.0 and usb.bold == {2}  # the best, but a policy is not a modality combination
    assert r"\multicolumn{1}{c}{Baselines} & \multicolumn{1}{c}{Policies (action streams)}" in tables.to_latex(table)
    assert "policies are action streams" in table.note


def test_columns_name_the_modality_combination():
    assert column_of((POINTCLOUD, FF), "x").label == "PointCloud+FF"
    assert column_of((WRIST,), "x").label == "Wrist Only"
    assert column_of((POINTCLOUD, FF, tactile_force_field_key("left")), "x").label == "PointCloud+FF(L,R)"
    assert column_of((), "hold").label == "hold"
    assert tables._tex("a_b & 50%") == r"a\_b \& 50\%"


def test_cells_carry_the_episode_bootstrap_interval_of_their_entry():
    """Records that name their held-out episode give every cell its bootstrap interval, in
    each format; the average over tasks has none."""
    from cw_client.shared.intervals import episode_bootstrap

    made = [entry("a", "insertion_usb", (POINTCLOUD,), {12: 2, 24: 1}, pairs=6, labelled=True, full=True),
            entry("b", "insertion_peg", (POINTCLOUD,), {12: 5, 24: 3}, pairs=6, labelled=True, full=True)]
    table = tables.main_table(main(made)[0])
    low, high = episode_bootstrap(made[0].episodes)
    assert table.rows[0].interval(0) == (low, high) and low < made[0].success_rate < high
    assert table.rows[-1].interval(0) is None
    cell = f"{100 * made[0].success_rate:.1f} [{100 * low:.1f}, {100 * high:.1f}]"
    assert f"| insertion_usb | {cell} |" in tables.to_markdown(table)
    parsed = list(csv.reader(io.StringIO(tables.to_csv(table))))
    assert [float(v) for v in parsed[1][2:5]] == pytest.approx([100 * made[0].success_rate, 100 * low, 100 * high])
    assert rf"\tiny [{100 * low:.1f}, {100 * high:.1f}]" in tables.to_latex(table)
    assert f"<small> [{100 * low:.1f}, {100 * high:.1f}]</small>" in tables.to_html(table)
    assert made[0].contact_success_rate == pytest.approx(0.5)  # pairs 0 and 3 at each offset: 1 of 2, 1 of 2


def test_complete_contact_slices_make_a_main_board_of_their_own_after_the_paper_slices(entries):
    contact = [dataclasses.replace(entry(f"{e.id}-contact", e.task, e.modalities, {12: 1, 24: 1}, full=True,
                                         kind=e.kind), pair_slice="contact",
                                   pairs={12: (100, 101, 102, 103), 24: (100, 101, 102, 103)})  # after the paper's
               for e in entries if e.full and e.split == "dev"]
    boards = main(entries + contact)
    assert [(b.split, b.pair_slice) for b in boards] == [("dev", "paper"), ("dev", "contact"), ("test", "paper")]
    assert sorted(e.id for e in boards[1].entries) == sorted(e.id for e in contact)  # no paper entry among them
    assert "of the contact slice" in boards[1].describe() and "slice" not in boards[0].describe()
