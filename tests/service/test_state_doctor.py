"""Damaged state is reported, quarantined and rebuilt where it can be, at server start and
by `cw-server doctor` (cw_server/service/state_doctor.py), on real job folders and stores."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from cw_server.cli.main import main as server_cli
from cw_server.eval.store import ResultStore
from cw_server.service.jobs import DONE, JobQueue
from cw_server.service.state_doctor import QUARANTINE, REPORT
from tests.live_server import LiveServer
from tests.service.test_job_store import ALICE, _finished_job_folder
from tests.service.wire import Raw

pytestmark = pytest.mark.timeout(300)

TORN = '{"id": "j-lost", "name": "m", "ta'


def damaged_state(state: Path, owner: str | None = "alice") -> bytes:
    """j-done: finished and in the store, its job.json then emptied; j-lost: a torn job.json
    and its checkpoint, no store entry. Returns the checkpoint file's bytes."""
    _finished_job_folder(state / "jobs", "j-done", owner)
    with ResultStore.in_state_dir(state) as store:
        JobQueue(state / "jobs", store)  # the finished job lands in the store
    (state / "jobs" / "j-done" / "job.json").write_text("")
    lost = state / "jobs" / "j-lost"
    lost.mkdir()
    (lost / "job.json").write_text(TORN)
    (lost / "checkpoint.tar").write_bytes(b"the submitted archive")
    return (lost / "checkpoint.tar").read_bytes()


def quarantined(state: Path) -> Path:
    (folder,) = (state / QUARANTINE).iterdir()
    return folder


def test_doctor_rebuilds_a_finished_jobs_record_and_keeps_the_rest_in_quarantine(tmp_path, capsys):
    checkpoint = damaged_state(tmp_path)
    assert server_cli(["doctor", "--state-dir", str(tmp_path)]) == 1  # j-lost needs a person
    out = capsys.readouterr().out
    assert "j-done" in out and "rebuilt from the results store" in out and "j-lost" in out and "not recoverable" in out
    job = json.loads((tmp_path / "jobs" / "j-done" / "job.json").read_text())
    assert (job["id"], job["state"], job["owner"], job["total"]) == ("j-done", DONE, "alice", 2)
    folder = quarantined(tmp_path)
    assert (folder / "jobs" / "j-done" / "job.json").read_text() == ""  # the damaged file is kept, not deleted
    assert (folder / "jobs" / "j-lost" / "job.json").read_text() == TORN
    assert (folder / "jobs" / "j-lost" / "checkpoint.tar").read_bytes() == checkpoint
    assert not (tmp_path / "jobs" / "j-lost").exists()
    report = json.loads((folder / REPORT).read_text())
    assert [(Path(f["path"]).name, f["recovered"]) for f in report] == [("j-done", True), ("j-lost", False)]
    with ResultStore.in_state_dir(tmp_path) as store:
        queue = JobQueue(tmp_path / "jobs", store)
        assert queue.status("j-done", ALICE)["state"] == DONE
        assert queue.result("j-done", ALICE)["summary"]["overall"]["success_rate"]["mean"] == 0.5
    assert server_cli(["doctor", "--state-dir", str(tmp_path)]) == 0  # repaired: nothing found again
    assert "no damaged state found" in capsys.readouterr().out


def test_doctor_quarantines_a_damaged_store_and_rebuilds_it_from_the_job_folders(tmp_path, capsys):
    _finished_job_folder(tmp_path / "jobs", "j-done", "alice")
    with ResultStore.in_state_dir(tmp_path) as store:
        JobQueue(tmp_path / "jobs", store)
    garbage = b"this is not a database" * 100
    (tmp_path / "results.sqlite").write_bytes(garbage)
    assert server_cli(["doctor", "--state-dir", str(tmp_path)]) == 1  # batch entries may have been only there
    assert ".recover" in capsys.readouterr().out
    assert (quarantined(tmp_path) / "results.sqlite").read_bytes() == garbage
    with ResultStore.in_state_dir(tmp_path) as store:
        assert [row["job"] for row in store.entries()] == ["j-done"]


def test_the_server_starts_on_damaged_state_reports_it_and_serves_the_rebuilt_job(tmp_path):
    damaged_state(tmp_path, owner=None)  # the anonymous user's, as without authentication
    with LiveServer(tmp_path, "--spare-workers", "0") as server:
        with Raw(server.address) as raw:
            assert raw.ok("job_status", {"job": "j-done"})["state"] == DONE
            assert [row["job"] for row in raw.ok("results")["results"]] == ["j-done"]
            assert raw.call("job_status", {"job": "j-lost"})["error"]["code"] == "NOT_FOUND"
        log = server.log()
    assert "damaged state" in log and "j-lost" in log and "not recoverable" in log
    folder = quarantined(tmp_path)
    assert (folder / "jobs" / "j-lost" / "job.json").read_text() == TORN
    assert len(json.loads((folder / REPORT).read_text())) == 2
