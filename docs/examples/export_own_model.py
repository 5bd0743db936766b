"""Export your own world model as a ContactWorld ONNX checkpoint (`contactworld-onnx/1`).

Needs only torch (and onnx, which torch.onnx.export uses); nothing from this repository.
The example model is an MLP over the point cloud (each point through a shared MLP, then
mean-pooled) with an MLP predictor; replace `PointMLPEncoder` and `MLPPredictor` with yours,
keeping the signatures:

    encoder.onnx    one input per observation key, (B, *shape) in its dtype -> "latent" (B, *L)
    predictor.onnx  "latent" (B, *L), "action" (B, A) -> "next_latent" (B, *L)
      or rollout.onnx "latent" (B, *L), "actions" (B, H, A) -> "latents" (B, H, *L)
    cost.onnx       (optional) "predicted" (B, P), "goal" (B, P) -> "cost" (B,)

B (and H) must be symbolic (dynamic_axes below): the server evaluates all 100 CEM candidates
of every environment in one call. Use only standard ONNX operators (the default export does),
keep weights inside the graph (no external data), and use a large finite number instead of
-inf in attention masks: non-finite constants are refused.

    python export_own_model.py --out my_model.tar
    cw submit my_model.tar --task insertion_usb --pairs-per-offset 5 --wait
"""
from __future__ import annotations

import argparse
import io
import json
import tarfile
import warnings

import torch
from torch import nn

OPSET = 17
POINTCLOUD = {"shape": [1024, 6], "dtype": "float32"}  # as the server renders it (cw_client.shared.modalities)


class PointMLPEncoder(nn.Module):
    """(B, 1024, 6) point cloud -> (B, latent): shared per-point MLP, mean pool, projection."""

    def __init__(self, latent: int = 32, hidden: int = 64) -> None:
        super().__init__()
        self.points = nn.Sequential(nn.Linear(6, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.out = nn.Sequential(nn.Linear(hidden, latent), nn.LayerNorm(latent))

    def forward(self, pointcloud: torch.Tensor) -> torch.Tensor:
        return self.out(self.points(pointcloud).mean(dim=1))


class MLPPredictor(nn.Module):
    """z_{t+1} = z_t + MLP([z_t, a_t])."""

    def __init__(self, latent: int = 32, action_dim: int = 6, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(latent + action_dim, hidden), nn.ReLU(), nn.Linear(hidden, latent))

    def forward(self, latent: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return latent + self.net(torch.cat([latent, action], dim=-1))


def onnx_bytes(module: nn.Module, example: tuple, inputs: list[str], output: str,
               axes: dict[str, dict[int, str]]) -> bytes:
    """One graph, exported with the given input / output names and symbolic axes."""
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), example, buffer, dynamo=False, opset_version=OPSET, input_names=inputs,
                          output_names=[output], dynamic_axes=axes)
    return buffer.getvalue()


def encoder_graph(encoder: nn.Module, observations: dict[str, dict]) -> bytes:
    keys = list(observations)
    dtypes = {"float32": torch.float32, "uint8": torch.uint8}
    example = tuple(torch.zeros((2, *observations[k]["shape"]), dtype=dtypes[observations[k]["dtype"]]) for k in keys)
    return onnx_bytes(encoder, example, keys, "latent", {**{k: {0: "batch"} for k in keys}, "latent": {0: "batch"}})


def predictor_graph(predictor: nn.Module, latent_shape: list[int], action_dim: int) -> bytes:
    example = (torch.zeros(2, *latent_shape), torch.zeros(2, action_dim))
    return onnx_bytes(predictor, example, ["latent", "action"], "next_latent",
                      {"latent": {0: "batch"}, "action": {0: "batch"}, "next_latent": {0: "batch"}})


def rollout_graph(rollout: nn.Module, latent_shape: list[int], action_dim: int) -> bytes:
    example = (torch.zeros(2, *latent_shape), torch.zeros(2, 3, action_dim))
    return onnx_bytes(rollout, example, ["latent", "actions"], "latents",
                      {"latent": {0: "batch"}, "actions": {0: "batch", 1: "horizon"},
                       "latents": {0: "batch", 1: "horizon"}})


def cost_graph(cost: nn.Module, planning_size: int) -> bytes:
    example = (torch.zeros(2, planning_size), torch.zeros(2, planning_size))
    return onnx_bytes(cost, example, ["predicted", "goal"], "cost",
                      {"predicted": {0: "batch"}, "goal": {0: "batch"}, "cost": {0: "batch"}})


def write_checkpoint(path: str, config: dict, graphs: dict[str, bytes]) -> None:
    """The plain tar the server reads: config.json first, then the graphs."""
    members = {"config.json": json.dumps(config, indent=2).encode(), **graphs}
    with tarfile.open(path, "w", format=tarfile.USTAR_FORMAT) as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size, info.mode = len(data), 0o644
            tf.addfile(info, io.BytesIO(data))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="the checkpoint archive to write (.tar)")
    parser.add_argument("--task", default="insertion_usb")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    latent, action_dim = 32, 6
    encoder, predictor = PointMLPEncoder(latent), MLPPredictor(latent, action_dim)
    # ... train encoder and predictor on your data here ...
    config = {
        "format": "contactworld-onnx/1",
        "task": args.task,
        "observations": {"pointcloud": POINTCLOUD},
        "action_dim": action_dim,
        "latent_shape": [latent],
        "planning_slice": None,  # or [start, stop]: plan on part of the flattened latent
        "provenance": {"model": "point MLP + MLP predictor", "torch": torch.__version__},
    }
    write_checkpoint(args.out, config, {"encoder.onnx": encoder_graph(encoder, config["observations"]),
                                        "predictor.onnx": predictor_graph(predictor, [latent], action_dim)})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
