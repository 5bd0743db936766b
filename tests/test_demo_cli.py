"""`cw-server demo`, the README's main job, end to end on its default slice: the numbers
the README states are computed here by the demo itself, not read from a stored file."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from cw_server.cli.main import main
from cw_server.paths import REFERENCE_CHECKPOINT

REFERENCE_SHA256 = "2af909b37190902e43706d2bd3663696da2cbd5e4f35466a52458d15fbe1d8dd"
README = Path(__file__).resolve().parents[1] / "README.md"
OFFSETS = ("12", "24", "36", "48")


def documented_demo_score() -> tuple[float, list[float]]:
    """The README's promise for the demo slice: overall and per-offset success, as fractions."""
    text = " ".join(README.read_text().split())
    found = re.search(r"the reference scores (\d+) % \((\d+) / (\d+) / (\d+) / (\d+) % by offset\)", text)
    assert found, "the README no longer states the demo's score in the form this test reads"
    overall, *per_offset = (int(n) / 100 for n in found.groups())
    return overall, per_offset


@pytest.mark.timeout(1800)  # 20 episodes: 32 s on 2 idle cores, many minutes on shared ones
def test_demo_scores_the_reference_as_the_readme_says_and_stops_the_server(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["demo", "--out", str(out), "--state-dir", str(tmp_path / "state")]) == 0
    summary = json.loads((out / "metrics_summary.json").read_text())
    submission = summary["submission"]
    assert {k: submission[k] for k in ("kind", "name", "checkpoint_sha256")} == {
        "kind": "checkpoint", "name": REFERENCE_SHA256[:12], "checkpoint_sha256": REFERENCE_SHA256}
    assert len(submission["content_hash"]) == 64 and submission["task"] == "insertion_usb"
    assert submission["modalities"] == ["pointcloud", "tactile_force_field_right"]
    assert [summary["benchmark"]["pairs"][o] for o in OFFSETS] == [[0, 1, 2, 3, 4]] * 4
    assert len(summary["episodes"]) == 20 and summary["provenance"]["torch"]
    overall, per_offset = documented_demo_score()
    assert summary["overall"]["success_rate"]["mean"] == pytest.approx(overall, abs=1e-9)
    assert [summary["per_offset"][o]["success_rate"]["mean"] for o in OFFSETS] == pytest.approx(per_offset, abs=1e-9)
    printed = capsys.readouterr()
    assert "success" in printed.out and "all" in printed.out.splitlines()[-2]
    # the job went through the server's queue, and the server is gone again
    jobs = list((tmp_path / "state" / "jobs").glob("*/job.json"))
    assert len(jobs) == 1 and json.loads(jobs[0].read_text())["state"] == "done"
    assert "shutting down" in (tmp_path / "state" / "server.log").read_text()


def test_demo_reports_a_checkpoint_for_another_task_as_an_error(tmp_path, capsys):
    assert main(["demo", "--task", "insertion_peg", "--checkpoint", str(REFERENCE_CHECKPOINT),
                 "--pairs-per-offset", "1", "--out", str(tmp_path / "out")]) == 2
    assert "trained for task 'insertion_usb'" in capsys.readouterr().err
    assert not (tmp_path / "out" / "metrics_summary.json").exists()
