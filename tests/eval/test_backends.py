"""The backend interface without a cluster: choosing a backend, what a backend's work is
(a loaded checkpoint or a baseline), and the checkpoint bytes a remote backend ships (the
Ray backend itself is exercised in test_ray_backend.py)."""
from __future__ import annotations

import shutil

import pytest
import torch

from cw_server.cli.main import main as cw_server
from cw_server.eval.backends import make_backend
from cw_server.eval.backends.base import Work
from cw_server.eval.backends.local import LocalBackend
from cw_server.eval.backends.shipped import load_shipped
from cw_server.eval.spec import EvaluationSpec
from cw_server.model.checkpoint import ChecksumMismatch, load_checkpoint, pack_checkpoint
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK

SPEC = EvaluationSpec(task=REFERENCE_TASK, offsets=(12,), pairs_per_offset=1, envs=1, threads=1)


def test_backends_are_chosen_by_name_and_misuse_is_refused(capsys):
    assert isinstance(make_backend("local"), LocalBackend)
    with pytest.raises(ValueError, match="unknown backend 'slurm'"):
        make_backend("slurm")
    with pytest.raises(ValueError, match="no address"):
        make_backend("local", "127.0.0.1:6379")
    assert cw_server(["serve", "--ray-address", "127.0.0.1:6379"]) == 2
    assert "--ray-address needs --backend ray" in capsys.readouterr().err


def test_the_shipped_bytes_are_the_validated_checkpoint_and_load_to_the_same_model(tmp_path):
    loaded = load_checkpoint(REFERENCE_CHECKPOINT)
    archive = Work(job="j", spec=SPEC, loaded=loaded, source=REFERENCE_CHECKPOINT).archive()  # from a folder
    packed = tmp_path / "checkpoint.tar"
    assert pack_checkpoint(REFERENCE_CHECKPOINT, packed) == loaded.sha256
    assert archive == packed.read_bytes()
    shipped = load_shipped(archive, loaded.sha256)
    assert shipped.sha256 == loaded.sha256
    ours, theirs = loaded.model.state_dict(), shipped.model.state_dict()
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    with pytest.raises(ChecksumMismatch):  # bytes that are not the validated checkpoint's
        load_shipped(archive, "0" * 64)


def test_a_checkpoint_replaced_after_validation_is_not_shipped(tmp_path):
    folder = tmp_path / "model"
    shutil.copytree(REFERENCE_CHECKPOINT, folder)
    archive = tmp_path / "checkpoint.tar"
    pack_checkpoint(folder, archive)
    loaded = load_checkpoint(archive)
    config = folder / "config.json"
    config.write_text(config.read_text().replace('"provenance": {', '"provenance": {"swapped": "yes", ', 1))
    pack_checkpoint(folder, archive)  # another valid checkpoint at the same path
    with pytest.raises(ChecksumMismatch, match="changed after validation"):
        Work(job="j", spec=SPEC, loaded=loaded, source=archive).archive()


def test_work_is_a_checkpoint_or_a_baseline_and_the_local_backend_plays_a_baseline():
    loaded = load_checkpoint(REFERENCE_CHECKPOINT)
    with pytest.raises(ValueError, match="exactly one"):
        Work(job="j", spec=SPEC, loaded=loaded, source=REFERENCE_CHECKPOINT, baseline="zero")
    with pytest.raises(ValueError, match="exactly one"):
        Work(job="j", spec=SPEC)
    with pytest.raises(ValueError, match="no checkpoint to ship"):
        Work(job="j", spec=SPEC, baseline="zero").archive()
    (result,) = LocalBackend().play(Work(job="j", spec=SPEC, baseline="zero"), [0])
    (record,) = result.records
    assert (result.unit, record["offset"], record["pair"], record["seed"]) == (0, 12, 0, 0)
    assert record["actions"] == [[0.0] * 6] * record["steps"] and record["planning_cost"] is None
