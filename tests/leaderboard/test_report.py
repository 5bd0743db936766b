"""The report folder from made-up entries (no videos, so no simulation)."""
from __future__ import annotations

from PIL import Image

from cw_client.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.leaderboard.report import ReportOptions, video_episodes, write_report
from tests.leaderboard.synthetic import entry

FF = tactile_force_field_key("right")


def test_report_of_comparable_and_apart_entries(tmp_path):
    entries = [entry("j-a", "insertion_usb", (POINTCLOUD, FF), {12: 3, 24: 1}, name="pc+ff"),
               entry("j-b", "insertion_usb", (POINTCLOUD,), {12: 1, 24: 0}, name="pc"),
               entry("j-c", "screwing_nut", (POINTCLOUD,), {12: 2, 24: 2}, name="pc"),
               entry("j-d", "insertion_usb", (POINTCLOUD, FF), {12: 1, 24: 1}, pairs=2, name="small")]
    index = write_report(entries, tmp_path, ReportOptions(videos_per_entry=0))
    assert index == tmp_path / "index.html"
    names = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert names == ["categories.png", "success_insertion_usb.png", "success_screwing_nut.png", "tactile_gain.png"]
    for name in names:
        with Image.open(tmp_path / "plots" / name) as image:
            assert image.format == "PNG"
    assert sorted(p.name for p in (tmp_path / "tables").iterdir()) == [
        f"{t}.{s}" for t in ("long_horizon", "main_table") for s in ("csv", "md", "tex")]
    assert sorted(p.name for p in (tmp_path / "entries").iterdir()) == ["j-a.html", "j-b.html", "j-c.html", "j-d.html"]
    page = (tmp_path / "index.html").read_text()
    main, apart = page.split("Entries on other slices")
    assert "entries/j-a.html" in main and "entries/j-d.html" not in main and "entries/j-d.html" in apart
    detail = (tmp_path / "entries" / "j-a.html").read_text()
    # 3 of 4 at offset 12: Wilson 95 % [30.1, 95.4] %
    assert "<td>75.0</td><td>30.1 - 95.4</td>" in detail and "No videos." in detail


def test_an_empty_state_still_makes_a_site(tmp_path):
    write_report([], tmp_path)
    assert "No finished entries yet." in (tmp_path / "index.html").read_text()


def test_videos_show_the_first_solved_and_the_first_unsolved_episode():
    one = entry("j", "insertion_usb", (POINTCLOUD,), {12: 1, 24: 0})  # episodes: 12 -> solved, 3 not; 24 -> none
    assert video_episodes(one, 2) == [0, 1]
    assert video_episodes(one, 3) == [0, 1, 2]
    none_solved = entry("k", "insertion_usb", (POINTCLOUD,), {12: 0})
    assert video_episodes(none_solved, 2) == [0, 1] and video_episodes(none_solved, 0) == []
