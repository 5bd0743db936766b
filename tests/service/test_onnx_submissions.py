"""Any world model through the real server: two architectures outside the reference family,
exported from torch to contactworld-onnx/1, are submitted, validated, planned with the
unchanged CEM in a job process and scored; crafted graphs are refused at submission."""
from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path

import onnxruntime
import pytest
import torch
from torch import nn

from cw_client.client import Client
from cw_client.jobs import submit_checkpoint, wait
from cw_client.shared.errors import InvalidArgument
from tests.model import onnx_graphs

ROOT = Path(__file__).resolve().parents[2]
SLICE = {"pairs_per_offset": 1, "offsets": [12]}
FORCE_FIELD = {"shape": [10, 14, 3], "dtype": "float32"}


def _example():
    """docs/examples/export_own_model.py, the guide's export script, as a module."""
    spec = importlib.util.spec_from_file_location("export_own_model", ROOT / "docs/examples/export_own_model.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class TouchEncoder(nn.Module):
    """Point cloud (shared per-point MLP, max pool) and force field (flattened MLP), concatenated."""

    def __init__(self, latent: int = 16) -> None:
        super().__init__()
        self.points = nn.Sequential(nn.Linear(6, 32), nn.ReLU(), nn.Linear(32, latent))
        self.touch = nn.Sequential(nn.Flatten(), nn.Linear(10 * 14 * 3, latent), nn.Tanh())

    def forward(self, pointcloud: torch.Tensor, tactile_force_field_right: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.points(pointcloud).amax(dim=1), self.touch(tactile_force_field_right)], dim=-1)


class TransformerRollout(nn.Module):
    """One causal self-attention block over action tokens conditioned on z_0: (z_0, a_1..H) -> z_1..H."""

    def __init__(self, latent: int = 32, action_dim: int = 6, width: int = 32, max_horizon: int = 16) -> None:
        super().__init__()
        self.embed_latent, self.embed_action = nn.Linear(latent, width), nn.Linear(action_dim, width)
        self.position = nn.Parameter(torch.randn(max_horizon, width) * 0.02)
        self.norm1, self.norm2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.qkv, self.project = nn.Linear(width, 3 * width), nn.Linear(width, width)
        self.mlp = nn.Sequential(nn.Linear(width, 2 * width), nn.GELU(), nn.Linear(2 * width, width))
        self.out = nn.Linear(width, latent)

    def forward(self, latent: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        steps = torch.arange(actions.shape[1])
        x = self.embed_action(actions) + self.embed_latent(latent)[:, None] + self.position[steps]
        q, k, v = self.qkv(self.norm1(x)).chunk(3, dim=-1)
        future = (steps[None, :] > steps[:, None]).float() * -1e9  # finite: -inf constants are refused
        attention = torch.softmax(q @ k.transpose(1, 2) / q.shape[-1] ** 0.5 + future, dim=-1)
        x = x + self.project(attention @ v)
        x = x + self.mlp(self.norm2(x))
        return latent[:, None] + self.out(x)


class WeightedDistance(nn.Module):
    def __init__(self, size: int) -> None:
        super().__init__()
        self.log_weight = nn.Parameter(torch.randn(size) * 0.1)

    def forward(self, predicted: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return ((predicted - goal) ** 2 * self.log_weight.exp()).sum(-1)


@pytest.fixture(scope="module")
def archives(tmp_path_factory):
    """What the guide's export script writes (an MLP over the point cloud, predictor.onnx) and a
    transformer (rollout.onnx over point cloud + force field, with cost.onnx) exported with its functions."""
    example, folder = _example(), tmp_path_factory.mktemp("onnx_models")
    example.main(["--out", str(folder / "mlp.tar")])
    torch.manual_seed(0)
    transformer_config = {"format": "contactworld-onnx/1", "task": None, "action_dim": 6, "latent_shape": [32],
                          "observations": {"pointcloud": example.POINTCLOUD, "tactile_force_field_right": FORCE_FIELD}}
    example.write_checkpoint(folder / "transformer.tar", transformer_config, {
        "encoder.onnx": example.encoder_graph(TouchEncoder(16), transformer_config["observations"]),
        "rollout.onnx": example.rollout_graph(TransformerRollout(32, 6), [32], 6),
        "cost.onnx": example.cost_graph(WeightedDistance(32), 32)})
    return {"mlp": folder / "mlp.tar", "transformer": folder / "transformer.tar"}


@pytest.fixture(scope="module")
def client(live_server):
    with Client(live_server.address, timeout_s=60.0) as client:
        yield client


@pytest.mark.parametrize("name", ["mlp", "transformer"])
def test_an_onnx_world_model_is_planned_on_the_server_and_scored(name, archives, client):
    job = submit_checkpoint(client, archives[name], "insertion_usb", name=name, **SLICE)
    summary = wait(client, job, poll_s=0.2, timeout_s=300)
    digest = hashlib.sha256(archives[name].read_bytes()).hexdigest()
    submission = summary["submission"]
    assert {k: submission[k] for k in ("kind", "name", "checkpoint_sha256")} == {
        "kind": "checkpoint", "name": name, "checkpoint_sha256": digest}
    assert len(submission["content_hash"]) == 64 and submission["parameters"] is None  # not read from graphs
    assert summary["planner"]["samples"] == 100 and summary["planner"]["horizon"] == 6
    assert summary["provenance"]["checkpoint_format"] == "contactworld-onnx/1"
    assert summary["provenance"]["onnxruntime"] == onnxruntime.__version__
    (episode,) = summary["episodes"]
    assert episode["offset"] == 12 and episode["pair"] == 0 and 1 <= episode["steps"] <= episode["budget"]
    assert episode["planning_cost"] is not None and len(episode["actions"]) == episode["steps"]
    assert any(any(abs(a) > 1e-3 for a in action) for action in episode["actions"])  # it planned, not idled
    assert summary["per_offset"]["12"]["pairs"] == 1
    assert any(r["job"] == job and r["checkpoint_sha256"] == digest for r in client.results()["results"])


def test_a_crafted_graph_is_refused_at_submission_with_its_reason(client, tmp_path):
    made = onnx_graphs.encoder()
    made.opset_import.append(onnx_graphs.helper.make_opsetid("com.microsoft", 1))
    graphs = {"encoder.onnx": made, "predictor.onnx": onnx_graphs.predictor()}
    path = onnx_graphs.archive(tmp_path / "custom.tar", graphs)
    jobs_before = client.results()["results"]
    with pytest.raises(InvalidArgument, match="CustomOperator: encoder.onnx imports the custom domain"):
        submit_checkpoint(client, path, "insertion_usb", **SLICE)
    assert client.results()["results"] == jobs_before


def test_an_onnx_model_is_refused_a_rollout_precision_it_cannot_plan_at(client, archives):
    with pytest.raises(InvalidArgument, match="rollout precision"):
        submit_checkpoint(client, archives["mlp"], "insertion_usb", rollout_precision="int8", **SLICE)


def test_the_guide_shows_the_export_script_the_tests_run():
    guide = (ROOT / "docs/own_world_model.md").read_text()
    script = (ROOT / "docs/examples/export_own_model.py").read_text()
    assert f"```python\n{script}```" in guide
