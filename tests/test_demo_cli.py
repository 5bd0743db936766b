"""`cw-server demo`, the README's main job, end to end on a one-pair-per-offset slice."""
from __future__ import annotations

import json

from cw_server.cli.main import main
from cw_server.paths import REFERENCE_CHECKPOINT

REFERENCE_SHA256 = "2af909b37190902e43706d2bd3663696da2cbd5e4f35466a52458d15fbe1d8dd"


def test_demo_scores_the_reference_through_a_live_server_and_stops_it(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["demo", "--pairs-per-offset", "1", "--out", str(out), "--state-dir", str(tmp_path / "state")]) == 0
    summary = json.loads((out / "metrics_summary.json").read_text())
    assert summary["submission"] == {"kind": "checkpoint", "name": REFERENCE_SHA256[:12],
                                     "checkpoint_sha256": REFERENCE_SHA256}
    assert [len(summary["benchmark"]["pairs"][o]) for o in ("12", "24", "36", "48")] == [1, 1, 1, 1]
    assert len(summary["episodes"]) == 4 and summary["provenance"]["torch"]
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
