"""The site from a real results store, read back in headless Chromium: every ranked board
on the task pages lists the store's ranking (cw_client.shared.leaderboard.boards, what `cw
results` prints) row for row, policies are labelled as policies, provenance is a table,
and plots are shown at their own size with text no smaller than plots.FONT_PT."""
from __future__ import annotations

import pytest
from matplotlib.text import Text

from cw_client.shared import leaderboard
from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.cli.main import main
from cw_server.eval.store import ResultStore
from cw_server.leaderboard import plots
from cw_server.leaderboard.board import main_boards, ranked_boards
from cw_server.leaderboard.site import task_page_name
from cw_server.leaderboard.store_entries import load_store
from tests.leaderboard import browser
from tests.leaderboard.synthetic import record

FF = tactile_force_field_key("right")
PC_FF, PC = (POINTCLOUD, FF), (POINTCLOUD,)
PLAN = {"horizon": 5, "samples": 64, "seeds": [0]}


@pytest.fixture(scope="module")
def state(tmp_path_factory):
    """Two tasks of a batch with its baselines, ties, an ablation pair, a policy, a partial
    slice and a test split: every way entries can fall on different boards."""
    state = tmp_path_factory.mktemp("state")
    with ResultStore.in_state_dir(state) as store:
        for task, base in (("insertion_usb", 0), ("insertion_peg", 1)):
            record(store, f"{task}-zero", task, {12: 0, 24: 0}, kind="baseline", full=True, name="zero")
            record(store, f"{task}-hold", task, {12: 1 + base, 24: 0}, kind="baseline", full=True, name="hold")
            record(store, f"{task}-touch", task, {12: 3, 24: 2 + base}, modalities=PC_FF, full=True, family="abl",
                   planner=PLAN, name="touch")
            record(store, f"{task}-blind", task, {12: 2, 24: 1}, modalities=PC, full=True, family="abl",
                   planner=PLAN, name="blind")
            record(store, f"{task}-servo", task, {12: 2, 24: 1}, kind="stream", modalities=PC, full=True,
                   finished="2026-12-18T11:00:00+00:00", name="servo")  # ties the blind model: listed after it
        record(store, "usb-small", "insertion_usb", {12: 2}, pairs=2, modalities=PC_FF)
        record(store, "usb-small-2", "insertion_usb", {12: 1}, pairs=2, kind="baseline")
        record(store, "usb-test", "insertion_usb", {12: 1, 24: 1}, split="test", full=True, modalities=PC_FF)
    return state


@pytest.fixture(scope="module")
def site(state, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "site"
    assert main(["leaderboard", "--state-dir", str(state), "--out", str(out), "--videos", "0"]) == 0
    return out


def store_boards(state) -> list[dict]:
    with ResultStore.in_state_dir(state) as store:
        return leaderboard.boards(store.entries(), split=None)


@pytest.mark.skipif(browser.chromium() is None, reason=browser.MISSING)
def test_every_board_on_the_site_ranks_as_the_store_does(state, site):
    expected = store_boards(state)
    tasks = sorted({b["task"] for b in expected})
    pages = ["site/index.html", *(f"site/tasks/{task_page_name(t)}" for t in tasks)]
    found, statuses = browser.probe(site.parent, pages)
    index, *task_pages = found
    shown = [board for page in task_pages for board in page["boards"]]
    assert len(shown) == len(expected) == 4  # usb: dev complete split, dev partial slice, test split; peg: dev
    for task, page in zip(tasks, task_pages, strict=True):
        mine = [b for b in expected if b["task"] == task]
        assert [b["board"] for b in page["boards"]] == [leaderboard.board_id(b) for b in mine]
        for board, want in zip(page["boards"], mine, strict=True):
            assert [(r["job"], int(r["rank"]), r["name"]) for r in board["rows"]] == [
                (e["job"], e["rank"], e["name"]) for e in want["entries"]], board["board"]
    usb = next(b for b in expected if b["task"] == "insertion_usb" and b["full"] and b["split"] == "dev")
    assert [(e["rank"], e["job"]) for e in usb["entries"]][1:3] == [(2, "insertion_usb-blind"),
                                                                      (2, "insertion_usb-servo")]  # a tie
    assert index["boards"] == []  # the index ranks nothing itself
    assert "Main table: split dev" in index["text"] and "Main table: split test" in index["text"]
    images = [i for page in found for i in page["images"]]
    assert images and all(i["width"] > 0 and i["shown"] >= i["width"] - 1 for i in images), images  # not scaled down
    links = [link for page in found for link in page["links"]]
    assert links and all(link["status"] == 200 for link in links), [link for link in links if link["status"] != 200]
    assert not [(path, code) for path, code in statuses if code >= 400 and path != "/favicon.ico"]


@pytest.mark.skipif(browser.chromium() is None, reason=browser.MISSING)
def test_a_policy_is_labelled_as_one_and_provenance_is_a_table(site):
    found, _ = browser.probe(site.parent, ["site/entries/insertion_usb-servo.html",
                                           "site/entries/insertion_usb-touch.html", "site/tasks/insertion_usb.html"])
    policy, model, task = found
    assert "policy (action stream)" in policy["text"] and "planner seeds" not in policy["text"]
    assert "world model" in model["text"] and "planner seeds" in model["text"] and "family\tabl" in model["text"]
    provenance = policy["text"].split("Provenance", 1)[1]
    assert "submission" in provenance and "{" not in provenance and policy["tables"] >= 4  # nested, not JSON
    assert "servo\tpolicy (action stream)" in task["text"]
    assert "Tactile gain of the ablation pairs on this board" in task["text"]
    assert "\t+25.0\t" in task["text"]  # (75 + 50) / 2 - (50 + 25) / 2


def test_the_main_table_holds_only_complete_splits_and_labels_the_policy_column(state, site):
    boards = ranked_boards(load_store(state).entries)
    dev, test = main_boards(boards)
    assert {e.id for e in dev.entries} == {f"{t}-{n}" for t in ("insertion_usb", "insertion_peg")
                                           for n in ("zero", "hold", "touch", "blind", "servo")}
    assert [e.id for e in test.entries] == ["usb-test"]
    main_csv = (site / "tables" / "main_table.csv").read_text().splitlines()[0]
    assert "servo (policy) success %" in main_csv and "PointCloud Only success %" in main_csv
    assert (site / "tables" / f"main_table-test-{test.version}.csv").exists()


def test_plot_text_is_legible_at_the_size_the_site_shows_it(state):
    boards = ranked_boards(load_store(state).entries)
    main_board = main_boards(boards)[0]
    figures = [plots.success_curve_figure(boards[0]), plots.category_bars_figure(main_board),
               plots.tactile_gain_figure(plots.tactile_gains(main_board.boards))]
    for figure in figures:
        sizes = [float(t.get_fontsize()) for t in figure.findobj(Text) if t.get_text()]
        assert sizes and min(sizes) >= plots.FONT_PT, sizes
        assert figure.get_figwidth() * figure.dpi <= plots.MAX_WIDTH_IN * plots.DPI
