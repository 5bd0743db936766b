"""Export a reference checkpoint (`contactworld-jepa-gru`) as a `contactworld-onnx/1` archive.

encoder.onnx is `WorldModel.encode` traced with the observation keys as named inputs
(normalisation statistics included). The dynamics become rollout.onnx: the one-layer GRU
cell stepped over the action sequence from z_0 is exactly a one-layer `torch.nn.GRU` over
the actions with initial state z_0, which exports to one ONNX GRU operator with the same
weights and a symbolic horizon. Vis.-Cost becomes the planning slice [0, latent_dim).
The archive is validated and loaded like any submission before it is written.
"""
from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import torch
from torch import nn

from cw_client.shared.modalities import MODALITY_SPECS
from cw_server import provenance
from cw_server.model.checkpoint import load_checkpoint
from cw_server.model.onnx.format import ENCODER, FORMAT, ROLLOUT, write_archive
from cw_server.model.world_model import WorldModel

OPSET = 17  # LayerNormalization is standard from 17


class _Encoder(nn.Module):
    def __init__(self, model: WorldModel) -> None:
        super().__init__()
        self.model, self.keys = model, tuple(model.config.modalities)

    def forward(self, *observations: torch.Tensor) -> torch.Tensor:
        return self.model.encode(dict(zip(self.keys, observations, strict=True)))


class _Rollout(nn.Module):
    """The GRU cell rolled over actions, as one nn.GRU (identical gates and weights)."""

    def __init__(self, cell: nn.GRUCell) -> None:
        super().__init__()
        self.gru = nn.GRU(cell.input_size, cell.hidden_size, batch_first=True)
        with torch.no_grad():
            for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
                getattr(self.gru, f"{name}_l0").copy_(getattr(cell, name))

    def forward(self, latent: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        latents, _ = self.gru(actions, latent[None])
        return latents


def _export(module: nn.Module, args: tuple, inputs: list[str], output: str, axes: dict[str, dict[int, str]]) -> bytes:
    buffer = io.BytesIO()
    with warnings.catch_warnings():  # the tracer's notes on shape checks and the RNN export's on batch_first
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, buffer, dynamo=False, opset_version=OPSET,  # type: ignore[arg-type]
                          input_names=inputs, output_names=[output], dynamic_axes=axes)  # (a file object works)
    return buffer.getvalue()


def reference_graphs(model: WorldModel) -> dict[str, bytes]:
    """encoder.onnx and rollout.onnx of a reference WorldModel (in eval mode)."""
    config = model.config
    keys = list(config.modalities)
    observations = tuple(torch.zeros((2, *MODALITY_SPECS[k].shape), dtype=getattr(torch, MODALITY_SPECS[k].dtype.name))
                         for k in keys)
    with torch.no_grad():
        encoder = _export(_Encoder(model).eval(), observations, keys, "latent",
                          {**{k: {0: "batch"} for k in keys}, "latent": {0: "batch"}})
        z = torch.zeros(2, model.latent_size)
        cell = model.predictor
        assert isinstance(cell, nn.GRUCell)
        rollout = _export(_Rollout(cell).eval(), (z, torch.zeros(2, 3, config.action_dim)),
                          ["latent", "actions"], "latents",
                          {"latent": {0: "batch"}, "actions": {0: "batch", 1: "horizon"},
                           "latents": {0: "batch", 1: "horizon"}})
    return {ENCODER: encoder, ROLLOUT: rollout}


def reference_manifest(model: WorldModel, task: str | None, provenance_: dict) -> dict:
    """config.json of the export of MODEL (PROVENANCE_ is completed with the export's own)."""
    config = model.config
    return {
        "format": FORMAT,
        "observations": {k: {"shape": list(MODALITY_SPECS[k].shape), "dtype": MODALITY_SPECS[k].dtype.name}
                         for k in config.modalities},
        "action_dim": config.action_dim,
        "latent_shape": [model.latent_size],
        "planning_slice": [0, config.latent_dim] if config.plan_cost == "visual" else None,
        "action_range": None if config.action_range is None else list(config.action_range),
        "task": task,
        "provenance": {**provenance_, "source_model": config.to_dict(), "created": provenance.now(),
                       "torch": torch.__version__, "opset": OPSET},
    }


def export_onnx(checkpoint: str | os.PathLike, out: str | os.PathLike) -> str:
    """Write the ONNX archive of reference CHECKPOINT to OUT (after validating it); returns its sha256."""
    from cw_server.model.onnx.runtime import load_onnx_checkpoint

    loaded = load_checkpoint(checkpoint)
    assert isinstance(loaded.model, WorldModel)  # the only architecture the reference loader builds
    with torch.random.fork_rng(devices=[]):
        graphs = reference_graphs(loaded.model)
    manifest = reference_manifest(loaded.model, loaded.task, {"exported_from": loaded.sha256,
                                                              "source_format": loaded.metadata["format"]})
    digest = write_archive(out, manifest, graphs)
    try:
        load_onnx_checkpoint(out, probe=True)  # exactly what the server's validator does
    except BaseException:
        Path(out).unlink(missing_ok=True)
        raise
    return digest
