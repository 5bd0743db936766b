"""What a checkpoint is, as opposed to how it was packed: its content hash and a summary.

The archive's sha256 (`checkpoint.checkpoint_sha256`) names a file: the same weights
tarred with other mtimes, member order or owners give another digest, and a folder and
any archive of it may differ. A leaderboard needs the identity of what is scored, so the
content hash covers exactly what decides the model's behaviour: the task it was trained
for, its architecture config and every tensor (name, dtype, shape and bytes), in sorted
order. Provenance and the optional metrics block are left out on purpose: they describe
the checkpoint without changing a single action it plans, so editing them must not make a
resubmission look like a new model.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass

import torch

from cw_server.model.kinds import load_world_model
from cw_server.model.onnx.format import FORMAT as ONNX_FORMAT

IDENTITY_FORMAT = "contactworld-content/1"  # part of the hash: a new scheme never collides with this one


@dataclass(frozen=True)
class ModelSummary:
    """What a leaderboard shows about a checkpoint besides its score."""

    content_hash: str
    archive_sha256: str
    task: str | None
    modalities: tuple[str, ...]
    latent_dim: int
    parameters: int | None

    def to_dict(self) -> dict:
        return {"content_hash": self.content_hash, "checkpoint_sha256": self.archive_sha256, "task": self.task,
                "modalities": list(self.modalities), "latent_dim": self.latent_dim, "parameters": self.parameters}


def content_hash(loaded) -> str:
    """sha256 over the task, the model config and every tensor of the loaded state dict; for
    an ONNX checkpoint (cw_server.model.kinds) over its config.json without provenance and
    metrics, and every graph's bytes."""
    digest = hashlib.sha256(IDENTITY_FORMAT.encode() + b"\0")
    if loaded.metadata.get("format") == ONNX_FORMAT:
        config = {k: v for k, v in loaded.metadata.items() if k not in ("provenance", "metrics")}
        digest.update(json.dumps(config, sort_keys=True, separators=(",", ":")).encode() + b"\0")
        for name, graph in sorted(loaded.graph_sha256.items()):
            digest.update(f"{name}|{graph}|".encode())
        return digest.hexdigest()
    header = {"task": loaded.task, "model": loaded.config.to_dict()}
    digest.update(json.dumps(header, sort_keys=True, separators=(",", ":")).encode() + b"\0")
    for name, tensor in sorted(loaded.model.state_dict().items()):
        flat = tensor.detach().contiguous().reshape(-1)
        digest.update(f"{name}|{str(tensor.dtype)}|{tuple(tensor.shape)}|".encode())
        digest.update(flat.view(torch.uint8).numpy().tobytes())  # raw bytes, whatever the dtype
    return digest.hexdigest()


def summarise(loaded) -> ModelSummary:
    """The checkpoint's identity and the config facts a results table prints (either kind;
    an ONNX model's parameter count is not read from its graphs: None)."""
    if loaded.metadata.get("format") == ONNX_FORMAT:
        return ModelSummary(content_hash=content_hash(loaded), archive_sha256=loaded.sha256, task=loaded.task,
                            modalities=tuple(loaded.config.modalities), latent_dim=int(loaded.config.latent_size),
                            parameters=None)
    return ModelSummary(content_hash=content_hash(loaded), archive_sha256=loaded.sha256, task=loaded.task,
                        modalities=tuple(loaded.config.modalities), latent_dim=int(loaded.config.latent_dim),
                        parameters=int(sum(p.numel() for p in loaded.model.parameters())))


def identify(path: str | os.PathLike) -> ModelSummary:
    """Load (with every safety check of the loader) and summarise the checkpoint at `path`."""
    return summarise(load_world_model(path))
