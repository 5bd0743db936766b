"""The reference suite shipped under assets/reference/suite (issue 24; benchmarks/study.py
--stage ship): each entry's checkpoint is within the size bound and loads for its task and
observations, its score files say what their own episode records say, the checkpoint
replays its recorded episodes, and its ONNX export (`cw-server export-onnx`) scores them alike.

The replay is the independent check: the records were played by `cw-server batch` in
another process, weeks of commits earlier or later; planning the first lockstep chunk of
the paper slice again (offset 12, pairs 0 and 1, planner seed 0, 2 environments, as the
study's batch plays it) must give the same outcome in the same number of steps."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cw_server.cli.main import main
from cw_server.data.pairs import load_pairs
from cw_server.env import make_env
from cw_server.eval.runner import run_pairs_parallel
from cw_server.model.kinds import load_world_model
from cw_server.paths import ASSETS_DIR
from cw_server.planning.cem import CEMConfig, CEMPlanner

SUITE = ASSETS_DIR / "reference" / "suite"
ENTRIES = sorted(p for p in SUITE.iterdir() if p.is_dir()) if SUITE.is_dir() else []
LIMIT_BYTES = 4 * 1024 * 1024
FIRST_CHUNK = (0, 1)  # offset 12: the first unit the study's batch (envs = 2) played


def _score(entry: Path, pair_slice: str) -> dict:
    return json.loads((entry / f"score_{pair_slice}.json").read_text())


def test_the_suite_ships_entries():
    assert ENTRIES, f"no reference entries under {SUITE}"


@pytest.mark.parametrize("entry", ENTRIES, ids=[e.name for e in ENTRIES])
def test_an_entry_is_small_loads_for_its_cell_and_its_scores_match_its_records(entry):
    task, modalities, _seed = entry.name.split("__")
    checkpoint = entry / "checkpoint"
    assert sum(f.stat().st_size for f in checkpoint.iterdir()) <= LIMIT_BYTES
    loaded = load_world_model(checkpoint)
    assert loaded.task == task and loaded.config.modalities == tuple(modalities.split("+"))
    assert (entry / "train_command.txt").read_text().startswith(f"cw-server train --data study/data/{task} ")
    pairs = load_pairs(task)
    for pair_slice in ("paper", "contact"):
        score = _score(entry, pair_slice)
        assert score["benchmark"]["pair_slice"] == pair_slice and score["benchmark"]["task"] == task
        for offset in (12, 24, 36, 48):
            played = [e for e in score["episodes"] if e["offset"] == offset]
            assert len(played) == len(pairs.with_offset(offset, pair_slice))  # every pair of the slice
            recounted = sum(bool(e["success"]) for e in played) / len(played)
            assert score["per_offset"][str(offset)]["success_rate"]["mean"] == pytest.approx(recounted)


def _images(entry: Path) -> bool:
    """An image model: its encoder resizes the camera's frame (antialiased bilinear), which
    the ONNX opset of contactworld-onnx/1 cannot express, so `export-onnx` refuses it."""
    return any(name in entry.name.split("__")[1].split("+") for name in ("wrist", "front"))


@pytest.mark.parametrize("entry", ENTRIES, ids=[e.name for e in ENTRIES])
def test_the_checkpoint_and_its_onnx_export_replay_the_recorded_episodes(entry, tmp_path, capsys):
    task = entry.name.split("__")[0]
    exported = tmp_path / "export.onnx.tar"
    status = main(["export-onnx", "--checkpoint", str(entry / "checkpoint"), "--out", str(exported)])
    if _images(entry):  # refused with the reason, nothing written
        assert status == 2 and "no ONNX form" in capsys.readouterr().err and not exported.exists()
    else:
        assert status == 0
    torch_model = load_world_model(entry / "checkpoint").model
    onnx_model = None if _images(entry) else load_world_model(exported).model
    pairs = [load_pairs(task).with_offset(12)[i] for i in FIRST_CHUNK]
    recorded = {e["pair"]: e for e in _score(entry, "paper")["episodes"] if e["offset"] == 12}
    envs = [make_env(task, modalities=torch_model.config.modalities) for _ in pairs]
    try:
        torch_records = run_pairs_parallel(envs, CEMPlanner(torch_model, CEMConfig(seed=0)), pairs, threads=1)
        onnx_records = [] if onnx_model is None else \
            run_pairs_parallel(envs, CEMPlanner(onnx_model, CEMConfig(seed=0)), pairs, threads=1)
    finally:
        for env in envs:
            env.close()
    for pair, ours in zip(pairs, torch_records, strict=True):
        assert (ours.success, ours.steps) == (recorded[pair.pair]["success"], recorded[pair.pair]["steps"])
    for ours, exported_run in zip(torch_records, onnx_records, strict=False):
        assert (exported_run.success, exported_run.steps) == (ours.success, ours.steps)
        # the same first plans; later, a near tie between two candidates' costs (float32
        # kernels differ by ~1e-6) may pick other elites, as any two runtimes may
        np.testing.assert_allclose(exported_run.actions[:3], ours.actions[:3], atol=1e-5, rtol=0)
