"""`cw-server export-onnx`: the reference checkpoint as contactworld-onnx/1 plans like the torch model.

Tolerance: latents agree within 1e-4 (measured about 2e-6: onnxruntime's float32 kernels vs
torch's), the CEM's executed actions within 1e-5 (the same elites are chosen, so the
actions, means of the same candidate rows, come out identical), episode outcomes exactly."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from cw_server.cli.main import main
from cw_server.data.pairs import load_pairs
from cw_server.env import make_env
from cw_server.eval.runner import run_pairs_parallel
from cw_server.model.checkpoint import LoadedCheckpoint
from cw_server.model.kinds import load_world_model
from cw_server.model.onnx.runtime import LoadedOnnx
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK
from cw_server.planning.cem import CEMConfig, CEMPlanner

PAIRS = (5, 8)  # offset 12: pairs the reference solves (in 12 and 2 steps on the recorded score)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "reference.onnx.tar"
    assert main(["export-onnx", "--checkpoint", str(REFERENCE_CHECKPOINT), "--out", str(out)]) == 0
    return out


def test_the_export_is_an_onnx_checkpoint_of_the_same_task_and_observations(exported):
    reference, onnx = load_world_model(REFERENCE_CHECKPOINT), load_world_model(exported)
    assert isinstance(reference, LoadedCheckpoint) and isinstance(onnx, LoadedOnnx)
    assert onnx.task == reference.task and onnx.config.modalities == reference.config.modalities
    assert onnx.config.latent_shape == (reference.model.latent_size,)
    assert onnx.metadata["provenance"]["exported_from"] == reference.sha256
    assert onnx.sha256 == hashlib.sha256(exported.read_bytes()).hexdigest()


def test_encode_and_rollout_match_the_torch_model(exported):
    reference, onnx = load_world_model(REFERENCE_CHECKPOINT).model, load_world_model(exported).model
    generator = torch.Generator().manual_seed(0)
    obs = {"pointcloud": torch.randn(5, 1024, 6, generator=generator),
           "tactile_force_field_right": torch.randn(5, 10, 14, 3, generator=generator)}
    actions = torch.rand(5, 6, 6, generator=generator) * 2 - 1
    with torch.inference_mode():
        z = reference.encode(obs)
        torch.testing.assert_close(onnx.encode(obs), z, atol=1e-4, rtol=0)
        torch.testing.assert_close(onnx.rollout(z, actions), reference.rollout(z, actions), atol=1e-4, rtol=0)


def test_planning_with_the_export_gives_the_torch_models_actions_and_outcomes(exported):
    reference, onnx = load_world_model(REFERENCE_CHECKPOINT).model, load_world_model(exported).model
    pairs = [load_pairs(REFERENCE_TASK).with_offset(12)[i] for i in PAIRS]
    envs = [make_env(REFERENCE_TASK, modalities=reference.config.modalities) for _ in pairs]
    try:
        torch_records = run_pairs_parallel(envs, CEMPlanner(reference, CEMConfig(seed=0)), pairs, threads=1)
        onnx_records = run_pairs_parallel(envs, CEMPlanner(onnx, CEMConfig(seed=0)), pairs, threads=1)
    finally:
        for env in envs:
            env.close()
    assert any(r.success for r in torch_records)  # a slice with a score to compare
    for ours, theirs in zip(onnx_records, torch_records, strict=True):
        assert (ours.success, ours.steps) == (theirs.success, theirs.steps)
        np.testing.assert_allclose(ours.actions, theirs.actions, atol=1e-5, rtol=0)
        np.testing.assert_allclose(ours.costs, theirs.costs, rtol=1e-3)
