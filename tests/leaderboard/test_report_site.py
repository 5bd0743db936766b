"""The whole report from a real server's finished jobs: the store loader, boards, plots, videos, the
site in a headless browser, and `cw-server video`."""
from __future__ import annotations

import re

import imageio_ffmpeg
import pytest
from PIL import Image

from cw_client.client import Client
from cw_client.jobs import submit_checkpoint, wait
from cw_client.shared.intervals import episode_bootstrap
from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.cli.main import main
from cw_server.leaderboard.store_entries import load_store
from cw_server.paths import ASSETS_DIR
from tests.leaderboard import browser

REFERENCE = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"
TASK = "insertion_usb"


@pytest.fixture(scope="module")
def jobs(live_server):
    """A finished job of the reference checkpoint on one pair at offset 12 (slices and their
    separation are tested on made-up entries in test_report.py)."""
    with Client(live_server.address) as client:
        job = submit_checkpoint(client, REFERENCE, TASK, pairs_per_offset=1, offsets=[12], name="ref-1")
        summaries = {job: wait(client, job, poll_s=0.2, timeout_s=240)}
    return live_server.state_dir, summaries


@pytest.fixture(scope="module")
def report(jobs, tmp_path_factory):
    state_dir, _ = jobs
    out = tmp_path_factory.mktemp("report") / "site"
    assert main(["leaderboard", "--state-dir", str(state_dir), "--out", str(out), "--videos", "1"]) == 0
    return out


def test_entries_are_loaded_from_the_results_store(jobs):
    state_dir, summaries = jobs
    loaded = load_store(state_dir)
    assert loaded.skipped == []
    entries = {e.id: e for e in loaded.entries}
    assert set(entries) == set(summaries)
    for job, summary in summaries.items():
        entry = entries[job]
        assert entry.modalities == (POINTCLOUD, tactile_force_field_key("right"))  # the store's submission row
        assert entry.split == "dev" and entry.benchmark_version == summary["benchmark"]["version"]
        assert entry.success_rate == summary["overall"]["success_rate"]["mean"]
        assert entry.per_offset[12].successes == sum(r["success"] for r in summary["episodes"])
        assert entry.per_offset[12].episodes == len(summary["episodes"]) == entry.pairs_per_offset
        assert entry.provenance["job"] == job and entry.provenance["checkpoint_sha256"] is not None


def test_report_files_hold_the_jobs_numbers(jobs, report):
    """One pair of one offset is a partial slice: ranked on its task's board, in no main table."""
    _, summaries = jobs
    ((job, played),) = summaries.items()
    assert not (report / "tables").exists()
    rate = played["overall"]["success_rate"]["mean"]
    low, high = episode_bootstrap(played["episodes"])  # the records name their held-out episodes
    assert low <= rate <= high
    page = (report / "tasks" / f"{TASK}.html").read_text()
    row = re.search(rf'<tr data-job="{job}">(.*?)</tr>', page)
    assert row is not None, page
    cells = re.findall(r"<td>(.*?)</td>", row.group(1))
    assert cells[0] == "1" and cells[2] == "world model" and "ref-1" in cells[1]
    assert cells[5:7] == [f"{100 * rate:.1f}", f"{100 * low:.1f} - {100 * high:.1f}"]
    (curve,) = (report / "plots").glob(f"success_{TASK}_*.png")
    with Image.open(curve) as image:
        assert image.format == "PNG" and image.width > 300
    assert not (report / "plots" / "tactile_gain.png").exists()  # no ablation pair
    videos = sorted((report / "videos").glob("*.mp4"))
    assert len(videos) == 1  # one per entry
    for html in (report / "index.html", report / "tasks" / f"{TASK}.html", report / "entries" / f"{job}.html"):
        hrefs = re.findall(r'(?:href|src)="([^"]+)"', html.read_text())
        assert hrefs and not [h for h in hrefs if h.startswith(("/", "http:", "https:", "file:"))]  # all relative


def test_a_second_run_keeps_the_videos_it_made(jobs, report):
    state_dir, _ = jobs
    before = {p.name: p.stat().st_mtime_ns for p in (report / "videos").iterdir()}
    assert main(["leaderboard", "--state-dir", str(state_dir), "--out", str(report), "--videos", "1"]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (report / "videos").iterdir()} == before  # no partial files


@pytest.mark.skipif(browser.chromium() is None, reason=browser.MISSING)
def test_the_site_shows_its_tables_plots_and_videos_in_a_browser(jobs, report):
    _, summaries = jobs
    pages = ["site/index.html", f"site/tasks/{TASK}.html"] + [f"site/entries/{job}.html" for job in summaries]
    found, statuses = browser.probe(report.parent, pages)
    index, task, *entry_pages = found
    assert index["title"] == "ContactWorld leaderboard"
    assert index["tables"] == 1 and "no main table" in index["text"]  # the tasks; no complete split was played
    assert [r["job"] for b in task["boards"] for r in b["rows"]] == list(summaries)
    assert task["images"] and all(i["width"] > 0 for i in task["images"]), task["images"]
    for page in entry_pages:
        assert page["tables"] >= 3 and "Provenance" in page["text"]  # facts, metrics, provenance (and its parts)
        assert len(page["videos"]) == 1
        video = page["videos"][0]
        assert video["error"] is None and video["width"] > 0 and video["duration"] > 0, video
    links = [link for page in found for link in page["links"]]
    assert links and all(link["status"] == 200 for link in links), links
    failed = [(path, code) for path, code in statuses if code >= 400 and path != "/favicon.ico"]
    assert not failed


@pytest.mark.skipif(browser.chromium() is None, reason=browser.MISSING)
def test_a_screenshot_of_the_index_is_not_blank(report, tmp_path):
    shot = tmp_path / "index.png"
    browser.screenshot(report.parent, "site/index.html", shot, size=(1000, 800))
    with Image.open(shot) as image:
        assert image.size == (1000, 800)
        colours = image.convert("L").getcolors(1 << 16)
        assert colours is not None and len(colours) > 20  # text, tables and plots, not one flat colour


def test_video_command_renders_one_episode_of_a_job(jobs, tmp_path, capsys):
    state_dir, summaries = jobs
    job, summary = next(iter(summaries.items()))
    out = tmp_path / "episode.mp4"
    assert main(["video", "--state-dir", str(state_dir), "--job", job, "--episode", "0", "--out", str(out)]) == 0
    frames = imageio_ffmpeg.read_frames(str(out))
    next(frames)
    assert sum(1 for _ in frames) == summary["episodes"][0]["steps"] + 1
    assert f"wrote {out}" in capsys.readouterr().out


@pytest.mark.parametrize("arguments, message", [
    (["--job", "j-nope", "--episode", "0"], "no finished job 'j-nope'"),
    (["--job", "../jobs", "--episode", "0"], "no finished job"),
    (["--episode", "99"], "has episodes 0 to 0"),
])
def test_video_command_refuses_what_does_not_exist(jobs, tmp_path, capsys, arguments, message):
    state_dir, summaries = jobs
    if "--job" not in arguments:
        arguments = ["--job", next(iter(summaries)), *arguments]
    assert main(["video", "--state-dir", str(state_dir), *arguments, "--out", str(tmp_path / "x.mp4")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.mp4").exists()
