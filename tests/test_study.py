"""benchmarks/study.py, the reference suite's driver, end to end at a tiny scale: collect,
train, score beside a baseline into one results store; run again, it redoes nothing; a
spec it cannot run is refused before anything runs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from cw_server.leaderboard.store_entries import load_store

REPO = Path(__file__).resolve().parents[1]
TINY = """
root = "study"
ship_to = "shipped"
observations = ["pointcloud"]
seeds = [0]

[tasks]
disassembly_lidded_loose = 2

[train]
steps = 2
batch = 2
threads = 1
checkpoint_every = 1
log_every = 1
latent_dim = 16
pointnet_widths = [8, 16]

[score]
slices = ["paper"]
baselines = ["zero"]
pairs_per_offset = 1
envs = 1
threads = 1

[predict]
episodes = 1
horizon = 2
stride = 4
"""


def _study(spec: Path, *arguments: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "benchmarks" / "study.py"), str(spec), *arguments],
                          capture_output=True, text=True, timeout=600, cwd=REPO)


def test_a_tiny_study_runs_every_stage_and_resumes_without_redoing_work(tmp_path):
    spec = tmp_path / "study.toml"
    spec.write_text(TINY)
    first = _study(spec)
    assert first.returncode == 0, first.stderr[-3000:]
    root = tmp_path / "study"
    cell = "disassembly_lidded_loose__pointcloud__s0"
    assert (root / "runs" / cell / "checkpoints" / "step_0000002").is_dir()
    entries = load_store(root / "state").entries
    assert sorted(e.submission for e in entries) == sorted([cell, "zero"])
    assert {e.family for e in entries if e.kind == "checkpoint"} == {"study-disassembly_lidded_loose-s0"}
    assert {e.task for e in entries} == {"disassembly_lidded_loose"}
    # the models were scored first, by the same batch without baselines (the same job ids)
    assert "baselines = []" in (root / "batch_paper_models.toml").read_text()
    errors = json.loads((root / "prediction" / f"{cell}.json").read_text())
    assert errors["steps"] == [1, 2] and errors["windows"] > 0
    assert all(v > 0 for kind in ("true", "zero", "random") for v in errors["mse"][kind])
    assert all(sum(o.episodes for o in e.per_offset.values()) == 4 for e in entries)  # 1 pair x 4 offsets
    again = _study(spec)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{cell}: trained" in again.stdout and " train " not in again.stdout  # no training command ran
    assert f"{cell}: rollout errors measured" in again.stdout and "prediction-error" not in again.stdout
    assert len(load_store(root / "state").entries) == len(entries)  # the batch found its jobs done
    # the report's figures, recomputed from the episode records
    report = subprocess.run([sys.executable, str(REPO / "benchmarks" / "study_report.py"), str(spec)],
                            capture_output=True, text=True, timeout=120, cwd=REPO)
    assert report.returncode == 0, report.stderr[-3000:]
    assert "1 of 1 cells scored" in report.stdout
    by_name = {e.submission: e for e in entries}
    for name in (cell, "zero"):
        played = by_name[name].episodes
        per_offset = [[e["success"] for e in played if e["offset"] == o] for o in (12, 24, 36, 48)]
        expected = f"{100 * sum(sum(s) / len(s) for s in per_offset) / 4:.1f}"
        row = next(line for line in report.stdout.splitlines() if line.startswith("| disassembly_lidded_loose |"))
        assert expected in row, (name, expected, row)
    rollout = next(line for line in report.stdout.splitlines() if line.startswith(f"| {cell} |"))
    true, random = errors["mse"]["true"][1], errors["mse"]["random"][1]
    assert f"{true:.4f} ({true / random:.2f})" in rollout
    # shipped only when named: the checkpoint, its score per slice recomputable from the records, its command
    assert not (tmp_path / "shipped").exists()
    shipped = _study(spec, "--stage", "ship")
    assert shipped.returncode == 0, shipped.stderr[-3000:]
    entry = tmp_path / "shipped" / cell
    assert sorted(p.name for p in (entry / "checkpoint").iterdir()) == ["config.json", "model.safetensors"]
    score = json.loads((entry / "score_paper.json").read_text())
    model = by_name[cell]
    assert sorted((e["offset"], e["pair"]) for e in score["episodes"]) == \
        sorted((e["offset"], e["pair"]) for e in model.episodes)
    assert all("actions" not in e for e in score["episodes"])
    assert [e["success"] for e in sorted(score["episodes"], key=lambda e: (e["offset"], e["pair"]))] == \
        [e["success"] for e in sorted(model.episodes, key=lambda e: (e["offset"], e["pair"]))]
    assert (entry / "train_command.txt").read_text().startswith("cw-server train --data study/data/")
    index = (tmp_path / "shipped" / "README.md").read_text()
    recounted = 100 * sum(e["success"] for e in model.episodes) / 4  # one pair per offset
    assert f"| {cell} |" in index and f"| {recounted:.1f} |" in index
    # a cell not trained yet: refused, or left out with --trained-only (nothing is redone)
    spec.write_text(TINY.replace("seeds = [0]", "seeds = [0, 1]"))
    refused = _study(spec, "--stage", "score")
    assert refused.returncode == 2 and "not trained yet" in refused.stderr
    partial = _study(spec, "--stage", "score", "--trained-only")
    assert partial.returncode == 0, partial.stderr[-3000:]
    assert "not trained yet: disassembly_lidded_loose__pointcloud__s1" in partial.stdout
    assert len(load_store(root / "state").entries) == len(entries)


def test_baselines_on_every_task_make_the_study_the_whole_dev_split(tmp_path):
    sys.path.insert(0, str(REPO / "benchmarks"))
    from study import batch_spec, load_study

    spec = tmp_path / "study.toml"
    spec.write_text(TINY.replace('baselines = ["zero"]', 'baselines = ["zero"]\nbaseline_tasks = "all"'))
    study = load_study(spec)
    full, models = batch_spec(study, "paper"), batch_spec(study, "paper", with_baselines=False)
    assert 'tasks = "all"' in full and 'baselines = ["zero"]' in full
    assert "baselines = []" in models and 'name = "study-paper"' in models  # the same batch: the same job ids
    assert 'tasks = ["disassembly_lidded_loose"]' in full  # each checkpoint still plays only its own task
    spec.write_text(TINY.replace('baselines = ["zero"]', 'baselines = ["zero"]\nbaseline_tasks = "some"'))
    refused = _study(spec, "--dry-run")
    assert refused.returncode == 2 and "baseline_tasks" in refused.stderr


def test_a_spec_it_cannot_run_is_refused_before_anything_runs(tmp_path):
    spec = tmp_path / "study.toml"
    spec.write_text(TINY.replace("latent_dim = 16", "latent_dimm = 16"))
    refused = _study(spec)
    assert refused.returncode == 2 and "latent-dimm" in refused.stderr
    spec.write_text(TINY.replace("disassembly_lidded_loose = 2", "disassembly_lided_loose = 2"))
    refused = _study(spec)
    assert refused.returncode == 2 and "disassembly_lided_loose" in refused.stderr
    assert not (tmp_path / "study").exists()
