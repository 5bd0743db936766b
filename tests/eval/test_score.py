"""Scoring a checkpoint: a real (tiny, untrained) model plans on real held-out pairs."""
from __future__ import annotations

import json
import os

import pytest

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.cli.main import main as cw_server
from cw_server.data.pairs import OFFSETS
from cw_server.eval.evaluation import evaluate_checkpoint
from cw_server.eval.spec import EvaluationSpec
from cw_server.eval.store import STORE_FILE, ResultStore
from cw_server.model.checkpoint import save_checkpoint
from cw_server.model.config import ModelConfig
from cw_server.model.world_model import WorldModel


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    config = ModelConfig(visual=POINTCLOUD, tactile="force_field", action_dim=6, latent_dim=16, taxel_dim=8,
                         pointnet_widths=(8, 16, 32))
    return save_checkpoint(WorldModel(config), tmp_path_factory.mktemp("ckpt") / "model", {"note": "untrained"},
                           task="insertion_usb")


def test_evaluate_plays_a_slice_of_every_offset_and_writes_a_summary(checkpoint, tmp_path, capsys):
    out = tmp_path / "eval"
    assert cw_server(["evaluate", "--checkpoint", str(checkpoint), "--task", "insertion_usb",
                      "--pairs-per-offset", "1", "--envs", "2", "--threads", "1", "--out", str(out)]) == 0
    summary = json.loads((out / "metrics_summary.json").read_text())
    assert summary["format"] == "contactworld-metrics/1"
    assert set(summary["per_offset"]) == {str(o) for o in OFFSETS}
    solved = {str(e["offset"]): float(e["success"]) for e in summary["episodes"]}  # one pair per offset
    assert {o: (row["pairs"], row["success_rate"]["mean"]) for o, row in summary["per_offset"].items()} == {
        o: (1, solved[o]) for o in solved}
    assert len(summary["submission"]["checkpoint_sha256"]) == 64
    assert summary["benchmark"]["version"].startswith("cw-bench-")
    assert summary["provenance"]["checkpoint_sha256"] == summary["submission"]["checkpoint_sha256"]
    assert {"torch", "pybullet", "numpy", "git_commit", "started", "finished"} <= set(summary["provenance"])
    assert len(summary["episodes"]) == 4 and all(e["steps"] >= 1 for e in summary["episodes"])
    assert "insertion_usb: success" in capsys.readouterr().out


def test_a_killed_evaluation_resumes_to_the_same_records(checkpoint, tmp_path):
    """An interrupted run (here: stopped after its first chunk) resumed in the same folder
    ends with exactly the records of an uninterrupted run: the folder's results store is
    the record of its episodes and the point it resumes from."""
    spec = EvaluationSpec(task="insertion_usb", offsets=(12, 24), pairs_per_offset=1, envs=1, threads=1)
    whole = evaluate_checkpoint(checkpoint, spec, tmp_path / "whole")
    calls = []
    assert evaluate_checkpoint(checkpoint, spec, tmp_path / "cut",
                               should_stop=lambda: calls.append(1) or len(calls) > 1) is None
    with ResultStore(tmp_path / "cut" / STORE_FILE) as store:
        (job,) = store.job_ids()
        assert store.episode_keys(job) == {(12, 0, 0)} and not store.has_summary(job)  # the first chunk is in
    assert not (tmp_path / "cut" / "metrics_summary.json").exists()
    progress = []
    resumed = evaluate_checkpoint(checkpoint, spec, tmp_path / "cut", on_progress=progress.append)
    untimed = lambda episodes: [{k: v for k, v in e.items() if k != "plan_ms_median"} for e in episodes]  # noqa: E731
    assert untimed(resumed["episodes"]) == untimed(whole["episodes"])
    assert resumed["per_offset"] == whole["per_offset"]
    assert [(p.done, p.last is None) for p in progress] == [(1, True), (2, False)]  # from the stored chunk on
    assert json.loads((tmp_path / "cut" / "metrics_summary.json").read_text()) == resumed
    # a third run finds every episode and the summary stored: nothing is played again
    played = []
    again = evaluate_checkpoint(checkpoint, spec, tmp_path / "cut", on_progress=played.append)
    assert played == [] and again == resumed
    assert "episodes.jsonl" not in os.listdir(tmp_path / "cut")
    with pytest.raises(ValueError, match="another spec"):
        evaluate_checkpoint(checkpoint, EvaluationSpec(task="insertion_usb", offsets=(12,), pairs_per_offset=1),
                            tmp_path / "cut")


def test_evaluation_spec_refuses_bad_values():
    for bad in ({"offsets": (13,)}, {"seeds": (-1,)}, {"pairs_per_offset": 0}, {"rollout_precision": "fp8"},
                {"envs": 0}):
        with pytest.raises(ValueError):
            EvaluationSpec(task="insertion_usb", **bad)


def test_evaluate_refuses_a_pickle_in_place_of_a_checkpoint(tmp_path, capsys):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"\x80\x04\x95\x00\x00\x00\x00\x00\x00\x00\x00.")
    assert cw_server(["evaluate", "--checkpoint", str(bad), "--task", "insertion_usb", "--pairs-per-offset", "1"]) == 2
    assert "cw-server evaluate" in capsys.readouterr().err


def test_prediction_error_reports_errors_per_horizon_for_true_zero_and_random_actions(checkpoint, tmp_path, capsys):
    from cw_server.data.collector import CollectConfig, collect

    data = tmp_path / "heldout.zarr"
    collect(CollectConfig(task="insertion_usb", out=data, episodes=1,
                          modalities=(POINTCLOUD, tactile_force_field_key("right")), progress=False), stream=None)
    assert cw_server(["prediction-error", "--checkpoint", str(checkpoint), "--data", str(data), "--episodes", "1",
                      "--horizon", "3", "--json"]) == 0
    out = capsys.readouterr().out
    report = json.loads(out[out.index("{"):])
    assert report["horizon"] == 3 and set(report["mse"]) == {"true", "zero", "random"}
    assert all(len(values) == 3 for values in report["mse"].values()) and report["windows"] > 0


def test_evaluate_writes_its_results_by_default_and_resumes_there(checkpoint, tmp_path, monkeypatch, capsys):
    from cw_server.model.checkpoint import checkpoint_sha256

    monkeypatch.chdir(tmp_path)
    args = ["evaluate", "--checkpoint", str(checkpoint), "--task", "insertion_usb", "--pairs-per-offset", "1",
            "--offsets", "12,24", "--envs", "1", "--threads", "1"]
    assert cw_server(args) == 0
    (folder,) = (tmp_path / "cw_eval").iterdir()
    assert folder.name.startswith(f"insertion_usb-{checkpoint_sha256(checkpoint)[:12]}-")
    first = json.loads((folder / "metrics_summary.json").read_text())
    assert f"results in cw_eval/{folder.name}" in capsys.readouterr().err
    assert cw_server(args) == 0  # the same command again: both chunks are stored, nothing is played twice
    with ResultStore(folder / STORE_FILE) as store:
        (job,) = store.job_ids()
        assert store.episode_keys(job) == {(12, 0, 0), (24, 0, 0)} and store.has_summary(job)
    assert json.loads((folder / "metrics_summary.json").read_text())["episodes"] == first["episodes"]
    assert cw_server([*args[:-4], "--envs", "2", "--threads", "1"]) == 0  # another spec: another folder
    assert len(list((tmp_path / "cw_eval").iterdir())) == 2
