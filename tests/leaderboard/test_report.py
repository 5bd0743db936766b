"""The report folder from made-up entries (no videos, so no simulation)."""
from __future__ import annotations

import re

from PIL import Image

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.leaderboard.report import ReportOptions, video_episodes, write_report
from tests.leaderboard.synthetic import entry

FF = tactile_force_field_key("right")


def test_report_of_a_complete_split_and_a_partial_slice(tmp_path):
    entries = [entry("j-a", "insertion_usb", (POINTCLOUD, FF), {12: 3, 24: 1}, name="pc+ff", full=True, family="f"),
               entry("j-b", "insertion_usb", (POINTCLOUD,), {12: 1, 24: 0}, name="pc", full=True, family="f"),
               entry("j-c", "screwing_nut", (POINTCLOUD,), {12: 2, 24: 2}, name="pc", full=True),
               entry("j-d", "insertion_usb", (POINTCLOUD, FF), {12: 1, 24: 1}, pairs=2, name="small")]
    index = write_report(entries, tmp_path, ReportOptions(videos_per_entry=0))
    assert index == tmp_path / "index.html"
    names = sorted(p.name for p in (tmp_path / "plots").iterdir())
    curves = [n for n in names if n.startswith("success_")]
    assert [n for n in names if n not in curves] == ["categories.png", "tactile_gain.png"]
    assert len(curves) == 3  # one per ranked board: usb complete, usb partial, nut complete
    for name in names:
        with Image.open(tmp_path / "plots" / name) as image:
            assert image.format == "PNG"
    assert sorted(p.name for p in (tmp_path / "tables").iterdir()) == [
        f"{t}.{s}" for t in ("long_horizon", "main_table") for s in ("csv", "md", "tex")]
    assert sorted(p.name for p in (tmp_path / "entries").iterdir()) == ["j-a.html", "j-b.html", "j-c.html", "j-d.html"]
    assert sorted(p.name for p in (tmp_path / "tasks").iterdir()) == ["insertion_usb.html", "screwing_nut.html"]
    page = (tmp_path / "index.html").read_text()
    assert "entries/" not in page  # the index holds the main table; entries are on their task's boards
    assert "tables/main_table.csv" in page and "tasks/insertion_usb.html" in page
    usb = (tmp_path / "tasks" / "insertion_usb.html").read_text()
    boards = re.findall(r'data-board="([^"]+)"', usb)
    assert len(boards) == 2 and "full split" in usb and "partial slice" in usb
    assert re.findall(r'data-job="([^"]+)"', usb) == ["j-a", "j-b", "j-d"]  # complete split ranked, then partial
    assert "Tactile gain of the ablation pairs" in usb and "+50.0" in usb  # (75 + 25) / 2 - (25 + 0) / 2
    detail = (tmp_path / "entries" / "j-a.html").read_text()
    # 3 of 4 at offset 12: Wilson 95 % [30.1, 95.4] %
    assert "<td>75.0</td><td>30.1 - 95.4</td>" in detail and "No videos." in detail
    assert "rank 1 of 2</a>" in detail


def test_without_a_complete_split_there_is_no_main_table_but_every_board(tmp_path):
    write_report([entry("j-d", "insertion_usb", (POINTCLOUD, FF), {12: 1}, pairs=2)], tmp_path,
                 ReportOptions(videos_per_entry=0))
    assert not (tmp_path / "tables").exists()
    assert "no main table" in (tmp_path / "index.html").read_text()
    assert 'data-job="j-d"' in (tmp_path / "tasks" / "insertion_usb.html").read_text()


def test_an_empty_state_still_makes_a_site(tmp_path):
    write_report([], tmp_path)
    assert "No finished entries yet." in (tmp_path / "index.html").read_text()


def test_videos_show_the_first_solved_and_the_first_unsolved_episode():
    one = entry("j", "insertion_usb", (POINTCLOUD,), {12: 1, 24: 0})  # episodes: 12 -> solved, 3 not; 24 -> none
    assert video_episodes(one, 2) == [0, 1]
    assert video_episodes(one, 3) == [0, 1, 2]
    none_solved = entry("k", "insertion_usb", (POINTCLOUD,), {12: 0})
    assert video_episodes(none_solved, 2) == [0, 1] and video_episodes(none_solved, 0) == []
