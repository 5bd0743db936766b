"""Checkpoint jobs: the upload archive, wait's outcomes over stand-in sockets, and a real
submit/wait/result round trip (plus refused uploads) against the live server."""
from __future__ import annotations

import hashlib
import io
import itertools
import tarfile

import pytest

from cw_client.client import Client
from cw_client.jobs import JobFailed, submit_checkpoint, upload, wait
from cw_client.shared import errors
from cw_client.shared.checkpoint_archive import upload_bytes
from cw_server.model.checkpoint import checkpoint_sha256
from cw_server.paths import ASSETS_DIR
from tests.client.fake_server import FakeServer, scripted

REFERENCE = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"
TASK = "insertion_usb"


# --- the archive ------------------------------------------------------------------------


def test_a_folder_is_archived_in_the_servers_canonical_form():
    data = upload_bytes(REFERENCE)
    assert hashlib.sha256(data).hexdigest() == checkpoint_sha256(REFERENCE)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as tf:
        members = tf.getmembers()
        contents = {m.name: tf.extractfile(m).read() for m in members}
    assert [m.name for m in members] == ["config.json", "model.safetensors"]
    assert all(m.mtime == 0 and m.uid == 0 and m.mode == 0o644 for m in members)
    assert contents == {name: (REFERENCE / name).read_bytes() for name in contents}


def test_an_archive_file_is_sent_as_it_is(tmp_path):
    archive = tmp_path / "ckpt.tar"
    archive.write_bytes(b"\x00" * 1536)
    assert upload_bytes(archive) == b"\x00" * 1536


def test_a_folder_without_its_weights_is_refused_locally(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        upload_bytes(tmp_path)


# --- wait over stand-in sockets -----------------------------------------------------------


def _status(state: str, done: int, **extra) -> dict:
    return {"job": "j-1", "name": "n", "task": TASK, "state": state, "progress": {"done": done, "total": 2},
            "submitted": "2024-01-01T00:00:00+00:00", "log_tail": [], **extra}


def test_wait_reports_each_change_once_and_returns_the_summary():
    states = iter([_status("queued", 0), _status("running", 0), _status("running", 0), _status("running", 1),
                   _status("done", 2)])
    answers = {"job_status": lambda body: next(states), "job_result": lambda body: {"summary": {"job": body["job"]}}}
    seen = []
    with FakeServer(scripted(answers)) as server, Client(server.address, timeout_s=2.0) as client:
        summary = wait(client, "j-1", poll_s=0.01, on_progress=seen.append)
    assert summary == {"job": "j-1"}
    assert [(s["state"], s["progress"]["done"]) for s in seen] == [("queued", 0), ("running", 0), ("running", 1),
                                                                   ("done", 2)]


def test_a_failed_job_raises_job_failed_with_its_log_tail():
    failed = _status("failed", 1, message="worker died", log_tail=["episode 1 ...", "RuntimeError: boom"])
    with FakeServer(scripted({"job_status": lambda body: failed})) as server, Client(server.address) as client:
        with pytest.raises(JobFailed) as caught:
            wait(client, "j-1", poll_s=0.01)
    assert not isinstance(caught.value, errors.ProtocolError)
    assert caught.value.message == "worker died" and caught.value.log_tail[-1] == "RuntimeError: boom"
    assert "RuntimeError: boom" in str(caught.value)


def test_a_cancelled_job_raises_cancelled_and_a_slow_one_deadline_exceeded():
    cancelled = _status("cancelled", 0, message="by request")
    with FakeServer(scripted({"job_status": lambda body: cancelled})) as server, Client(server.address) as client:
        with pytest.raises(errors.Cancelled, match="by request"):
            wait(client, "j-1", poll_s=0.01)
    with FakeServer(scripted({"job_status": lambda body: _status("running", 0)})) as server, \
            Client(server.address) as client:
        with pytest.raises(errors.DeadlineExceeded):
            wait(client, "j-1", poll_s=0.05, timeout_s=0.2)


def test_upload_sends_in_order_chunks_of_the_servers_size():
    counter = itertools.count()
    answers = {"upload_begin": lambda body: {"upload": "u-1", "chunk_bytes": 1000},
               "upload_chunk": lambda body: {"upload": "u-1", "received": body["offset"] + len(body["data"]),
                                             "n": next(counter)}}
    data = bytes(range(256)) * 10
    with FakeServer(scripted(answers)) as server, Client(server.address) as client:
        assert upload(client, data) == "u-1"
    begin, *chunks = server.requests
    assert begin["body"] == {"size": 2560, "sha256": hashlib.sha256(data).hexdigest()}
    assert [c["body"]["offset"] for c in chunks] == [0, 1000, 2000]
    assert b"".join(c["body"]["data"] for c in chunks) == data


# --- against the real server --------------------------------------------------------------



def test_submit_and_wait_return_the_jobs_summary(client):
    job = submit_checkpoint(client, REFERENCE, TASK, pairs_per_offset=1, offsets=[12], name="reference")
    seen = []
    summary = wait(client, job, poll_s=0.2, on_progress=seen.append, timeout_s=120)
    sha = checkpoint_sha256(REFERENCE)
    assert summary["format"] == "contactworld-metrics/1"
    assert summary["submission"]["kind"] == "checkpoint" and summary["submission"]["checkpoint_sha256"] == sha
    assert summary["submission"]["name"] == "reference"
    assert summary["benchmark"]["pairs"] == {"12": [0]} and len(summary["episodes"]) == 1
    assert seen[-1]["state"] == "done" and seen[-1]["progress"] == {"done": 1, "total": 1, "eta_s": 0.0}
    assert client.job_result(job)["summary"] == summary
    finished = {r["job"]: r for r in client.results()["results"]}
    assert finished[job]["checkpoint_sha256"] == sha
    assert finished[job]["success_rate"] == summary["overall"]["success_rate"]["mean"]
    assert finished[job]["content_hash"] == summary["submission"]["content_hash"] != sha
    assert finished[job]["modalities"] == summary["submission"]["modalities"] == ["pointcloud",
                                                                                  "tactile_force_field_right"]


def test_an_upload_whose_sha256_does_not_match_is_refused(client):
    data = upload_bytes(REFERENCE)
    began = client.upload_begin(len(data), hashlib.sha256(b"something else").hexdigest())
    for offset in range(0, len(data), began["chunk_bytes"]):
        client.upload_chunk(began["upload"], offset, data[offset:offset + began["chunk_bytes"]])
    with pytest.raises(errors.FailedPrecondition, match="sha256"):
        client.submit(began["upload"], TASK, pairs_per_offset=1, offsets=[12])


def test_a_chunk_out_of_order_is_refused_with_the_expected_offset(client):
    began = client.upload_begin(100, hashlib.sha256(b"x" * 100).hexdigest())
    with pytest.raises(errors.FailedPrecondition, match="0"):
        client.upload_chunk(began["upload"], 50, b"x" * 50)
    assert client.upload_chunk(began["upload"], 0, b"x" * 50)["received"] == 50


def test_a_malformed_checkpoint_is_invalid_argument(client):
    upload_id = upload(client, b"this is not a tar archive")
    with pytest.raises(errors.InvalidArgument):
        client.submit(upload_id, TASK)


def test_an_archive_file_job_cancelled_makes_wait_raise_cancelled(client, tmp_path):
    archive = tmp_path / "reference.tar"
    archive.write_bytes(upload_bytes(REFERENCE))
    job = submit_checkpoint(client, archive, TASK, offsets=[12])  # all pairs: still running when cancelled
    assert client.cancel(job)["state"] in ("cancelled", "queued", "running")
    with pytest.raises(errors.Cancelled):
        wait(client, job, poll_s=0.2, timeout_s=120)
    with pytest.raises(errors.Cancelled):
        client.job_result(job)
