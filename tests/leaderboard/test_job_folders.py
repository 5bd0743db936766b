"""Entries from job folders: finished jobs load, others are left out, broken ones are
reported and skipped without hiding the rest."""
from __future__ import annotations

import json
import tarfile

import pytest

from cw_client.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.leaderboard.job_folders import JobFolderError, checkpoint_modalities, job_entry, load_state_dir
from cw_server.paths import ASSETS_DIR
from tests.leaderboard.synthetic import summary

REFERENCE = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"


def job_folder(state, job_id: str, state_name: str = "done", *, published: bool = False, summary_text=None):
    folder = state / "jobs" / job_id
    folder.mkdir(parents=True)
    (folder / "job.json").write_text(json.dumps({"id": job_id, "state": state_name, "published": published,
                                                 "finished": "2026-12-18T10:00:00+00:00", "owner": "alice"}))
    made = summary(job_id, "insertion_usb", {12: 1}, pairs=3, version="cw-bench-2-x")  # 1 of 3 solved
    (folder / "metrics_summary.json").write_text(summary_text or json.dumps(made))
    with tarfile.open(folder / "checkpoint.tar", "w") as tar:
        for member in ("config.json", "model.safetensors"):
            tar.add(REFERENCE / member, arcname=member)
    return folder


def test_finished_jobs_load_and_others_are_left_out(tmp_path):
    job_folder(tmp_path, "j-done", published=True)
    job_folder(tmp_path, "j-private")
    job_folder(tmp_path, "j-running", "running")
    job_folder(tmp_path, "j-broken", summary_text="{not json")
    (tmp_path / "jobs" / "j-empty").mkdir()  # a crash before the first record
    loaded = load_state_dir(tmp_path)
    assert sorted(e.id for e in loaded.entries) == ["j-done", "j-private"]
    assert len(loaded.skipped) == 1 and loaded.skipped[0].startswith("j-broken:")
    entry = next(e for e in loaded.entries if e.id == "j-done")
    assert entry.modalities == (POINTCLOUD, tactile_force_field_key("right"))
    assert entry.per_offset[12].successes == 1 and entry.per_offset[12].episodes == 3
    assert entry.success_rate == pytest.approx(1 / 3)
    assert entry.provenance["owner"] == "alice" and entry.provenance["job"] == "j-done"
    assert [e.id for e in load_state_dir(tmp_path, published_only=True).entries] == ["j-done"]


def test_job_entry_by_id_refuses_missing_and_unfinished_jobs(tmp_path):
    job_folder(tmp_path, "j-done")
    job_folder(tmp_path, "j-running", "running")
    assert job_entry(tmp_path, "j-done").id == "j-done"
    for job_id, message in (("j-none", "no job"), ("../jobs", "no job"), ("j-running", "has not finished")):
        with pytest.raises(JobFolderError, match=message):
            job_entry(tmp_path, job_id)


def test_a_checkpoint_without_a_model_config_is_refused(tmp_path):
    archive = tmp_path / "checkpoint.tar"
    (tmp_path / "config.json").write_text(json.dumps({"model": {"architecture": "something-else"}}))
    with tarfile.open(archive, "w") as tar:
        tar.add(tmp_path / "config.json", arcname="config.json")
    with pytest.raises(JobFolderError, match="names no model config"):
        checkpoint_modalities(archive)
    (tmp_path / "other.tar").write_bytes(b"not an archive at all")
    with pytest.raises(JobFolderError, match="cannot read config.json"):
        checkpoint_modalities(tmp_path / "other.tar")
