"""The site's boards are `cw results`' boards: entries loaded from a real results store rank
exactly as the store's own rows do, a slice is one slice whatever order its offsets were
played in, and tactile gains are taken only within a declared ablation family."""
from __future__ import annotations

import pytest

from cw_client.shared import leaderboard
from cw_client.shared.modalities import POINTCLOUD, WRIST, tactile_force_field_key
from cw_server.eval.store import ResultStore
from cw_server.leaderboard.board import ranked_boards
from cw_server.leaderboard.plots import tactile_gains
from cw_server.leaderboard.site import SiteContent, task_page
from cw_server.leaderboard.store_entries import load_store
from tests.leaderboard.synthetic import entry, record

FF = tactile_force_field_key("right")
PC_FF, PC = (POINTCLOUD, FF), (POINTCLOUD,)


@pytest.fixture
def state(tmp_path):
    with ResultStore.in_state_dir(tmp_path) as store:
        record(store, "u-best", "insertion_usb", {12: 4, 24: 2}, full=True)
        record(store, "u-tie-late", "insertion_usb", {12: 4, 24: 2}, full=True, finished="2026-12-19T00:00:00+00:00")
        # played 24 first; as successful, on easier pairs: ranked by hard success below the two
        record(store, "u-reversed", "insertion_usb", {24: 4, 12: 4}, hard={24: 0, 12: 2}, full=True)
        record(store, "u-low", "insertion_usb", {12: 1, 24: 0}, full=True, kind="baseline")
        record(store, "u-small", "insertion_usb", {12: 2, 24: 2}, pairs=2)
        record(store, "u-test", "insertion_usb", {12: 1, 24: 1}, split="test", full=True)
        record(store, "p-stream", "insertion_peg", {12: 3, 24: 3}, kind="stream", full=True, family="f")
    return tmp_path


def test_entries_from_the_store_rank_as_the_stores_rows(state):
    entries = load_store(state).entries
    with ResultStore.in_state_dir(state) as store:
        rows = {row["job"]: row for row in store.entries()}
        expected = leaderboard.boards(list(rows.values()), split=None)
    for e in entries:  # what the ranking reads is what the store says
        assert e.ranking_row() == {k: rows[e.id][k] for k in e.ranking_row()}, e.id
    found = ranked_boards(entries)
    assert [(b.id, list(zip(b.ranks, [e.id for e in b.entries], strict=True))) for b in found] == [
        (leaderboard.board_id(b), [(r["rank"], r["job"]) for r in b["entries"]]) for b in expected]
    usb = next(b for b in found if b.task == "insertion_usb" and b.full and b.split == "dev")
    # ties on (success, hard success) share a rank, then the first finished is listed first; offsets
    # played in another order are the same slice, on the same board
    assert list(zip(usb.ranks, (e.id for e in usb.entries), strict=True)) == [
        (1, "u-best"), (1, "u-tie-late"), (3, "u-reversed"), (4, "u-low")]
    assert [e.success_rate for e in usb.entries[:3]] == [0.75] * 3 and usb.entries[2].hard_success_rate == 0.5
    assert len(found) == 4 and {b.id for b in found} == {leaderboard.board_id(b) for b in expected}


def test_a_slice_is_named_by_its_pairs_not_by_the_order_they_were_played_in():
    assert leaderboard.slice_id({"24": [1, 0], "12": [0]}) == leaderboard.slice_id({12: [0], 24: [0, 1]})
    assert leaderboard.slice_id({"12": [0]}) != leaderboard.slice_id({"12": [1]})
    played = entry("x", "insertion_usb", PC, {24: 1, 12: 1})
    assert played.slice_id == entry("y", "insertion_usb", PC, {12: 1, 24: 1}).slice_id



def test_offsets_played_in_either_order_are_one_board_listed_in_increasing_order(tmp_path):
    """Issue 26: [24, 12] and [12, 24] are one slice, so one board in `cw results` and on the
    site's task page, described as offsets 12,24 whichever entry was first on it."""
    with ResultStore.in_state_dir(tmp_path) as store:
        record(store, "late-first", "insertion_usb", {24: 2, 12: 4}, full=True)  # finished first, played 24 first
        record(store, "early-first", "insertion_usb", {12: 4, 24: 1}, full=True, finished="2026-12-19T00:00:00+00:00")
        rows = store.entries()
    (board,) = leaderboard.boards(rows)
    assert [e["job"] for e in board["entries"]] == ["late-first", "early-first"]
    assert board["offsets"] == [12, 24] and list(board["pairs"]) == ["12", "24"]
    assert "offsets 12,24" in leaderboard.table([board])
    (site_board,) = ranked_boards(load_store(tmp_path).entries)
    assert site_board.id == leaderboard.board_id(board) and site_board.offsets == (12, 24)
    page = task_page("insertion_usb", SiteContent(mains=(), boards=(site_board,), curves={}, gains=(), videos={}))
    assert page.count("data-board=") == 1 and "offsets 12,24" in page and "offsets 24,12" not in page

def gains_of(entries):
    return [(g.family, g.tactile.id, g.vision.id, round(100 * g.overall, 1))
            for g in tactile_gains(ranked_boards(entries))]


def test_no_tactile_gain_between_entries_that_declare_no_ablation():
    """The issue's case: a point-cloud-only model minus an unrelated point cloud + force
    field model is no tactile gain."""
    assert gains_of([entry("ref", "insertion_usb", PC_FF, {12: 2, 24: 1}),
                     entry("mlp", "insertion_usb", PC, {12: 3, 24: 2})]) == []
    assert gains_of([entry("ref", "insertion_usb", PC_FF, {12: 2, 24: 1}, family="ref"),
                     entry("mlp", "insertion_usb", PC, {12: 3, 24: 2}, family="mlp")]) == []


def test_the_gain_of_an_ablation_pair_and_what_breaks_the_pair():
    plan = {"horizon": 5, "samples": 64, "seeds": [0], "envs": 4, "threads": 2}
    pair = [entry("touch", "insertion_usb", PC_FF, {12: 3, 24: 2}, family="abl", planner=plan),  # 62.5
            entry("touch-worse", "insertion_usb", PC_FF, {12: 0, 24: 0}, family="abl", planner=plan),
            entry("blind", "insertion_usb", PC, {12: 1, 24: 1}, family="abl",  # 25.0
                  planner={**plan, "envs": 1, "threads": 8})]  # run differently, planned the same
    assert gains_of(pair) == [("abl", "touch", "blind", 37.5)]  # the best ranked PC+FF stands for its modalities
    (gain,) = tactile_gains(ranked_boards(pair))
    assert gain.per_offset == pytest.approx({12: 0.5, 24: 0.25})
    assert gain.label == "abl: PointCloud+FF vs PointCloud Only"
    other_planner = [*pair[:2], entry("blind", "insertion_usb", PC, {12: 1, 24: 1}, family="abl",
                                      planner={**plan, "samples": 128})]
    assert gains_of(other_planner) == []
    other_slice = [pair[0], entry("blind", "insertion_usb", PC, {12: 1, 24: 1}, pairs=2, family="abl", planner=plan)]
    assert gains_of(other_slice) == []
    other_view = [pair[0], entry("wrist", "insertion_usb", (WRIST,), {12: 1, 24: 1}, family="abl", planner=plan)]
    assert gains_of(other_view) == []  # differs in more than touch
    baseline = [pair[0], entry("blind", "insertion_usb", PC, {12: 1, 24: 1}, family="abl", planner=plan,
                               kind="stream")]
    assert gains_of(baseline) == []  # a policy is no world model of the family
