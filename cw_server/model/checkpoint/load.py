"""Loading: the server builds the architecture the manifest names and fills it with tensors.

After the container, config.json and the safetensors header are checked, the header is
compared with the architecture built on the meta device (no memory): the same tensor
names, shapes and dtypes, and a model no larger than max_bytes. Only then is the data
read by safetensors, every float checked finite, and a strict `load_state_dict` made into
a freshly built model, put in eval mode.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from cw_server.model.checkpoint.archive import open_checkpoint
from cw_server.model.checkpoint.digest import canonical_sha256, check_sha256
from cw_server.model.checkpoint.errors import MalformedCheckpoint, NonFiniteWeights, TensorMismatch, check_limit
from cw_server.model.checkpoint.format import (
    CONFIG_NAME,
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_CONFIG_BYTES,
    DEFAULT_MAX_HEADER_BYTES,
    WEIGHTS_NAME,
)
from cw_server.model.checkpoint.manifest import parse_manifest
from cw_server.model.checkpoint.safetensors_header import DTYPE_NAMES, parse_safetensors_header
from cw_server.model.config import ConfigError, ModelConfig

TensorSpecs = dict[str, tuple[tuple[int, ...], torch.dtype]]


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A loaded checkpoint: the model and what its config.json says about it."""

    model: torch.nn.Module  # in eval mode
    config: ModelConfig
    metadata: dict  # the whole config.json: format, format_version, model, task, provenance, metrics
    sha256: str  # of the archive bytes (a folder: of its canonical archive)

    @property
    def task(self) -> str | None:
        return self.metadata.get("task")

    @property
    def provenance(self) -> dict:
        return self.metadata["provenance"]


def build_model(config: ModelConfig) -> torch.nn.Module:
    """The server-owned architecture a config names (the one place a model is built)."""
    from cw_server.model.world_model import WorldModel  # lazy: torch model code loads on demand

    return WorldModel(config)


def expected_tensors(config: ModelConfig) -> TensorSpecs:
    """Name -> (shape, dtype) of every tensor a checkpoint of CONFIG stores; allocates nothing."""
    try:
        with torch.device("meta"):
            model = build_model(config)
    except (ConfigError, ValueError, TypeError, RuntimeError) as error:
        raise MalformedCheckpoint(f"model config builds no model: {error}") from None
    return {name: (tuple(t.shape), t.dtype) for name, t in model.state_dict().items()}


def match_tensors(found: TensorSpecs, expected: TensorSpecs, error: type[Exception] = TensorMismatch) -> None:
    """Raise ERROR unless FOUND has exactly EXPECTED's names, shapes and dtypes."""
    missing = sorted(set(expected) - set(found))
    extra = sorted(set(found) - set(expected))
    if missing or extra:
        raise error(f"tensors do not match the architecture: missing {missing[:10]}"
                    f"{' ...' if len(missing) > 10 else ''}, unexpected {[n[:80] for n in extra[:10]]}"
                    f"{' ...' if len(extra) > 10 else ''}")
    for name, (shape, dtype) in expected.items():
        if found[name] != (shape, dtype):
            raise error(f"tensor {name!r} is {list(found[name][0])} {DTYPE_NAMES.get(found[name][1], found[name][1])}; "
                        f"the architecture needs {list(shape)} {DTYPE_NAMES.get(dtype, dtype)}")


def load_checkpoint(path: str | os.PathLike, max_bytes: int = DEFAULT_MAX_BYTES, *,
                    max_config_bytes: int = DEFAULT_MAX_CONFIG_BYTES,
                    max_header_bytes: int = DEFAULT_MAX_HEADER_BYTES,
                    expected_sha256: str | None = None) -> LoadedCheckpoint:
    """Load the checkpoint folder or archive at PATH into a server-built model, in eval mode.

    Never unpickles. Refuses anything malformed with a CheckpointError subclass (see the
    package docstring for the checks and their order). EXPECTED_SHA256, when given, is checked
    against the same bytes that are loaded.
    """
    blobs, digest = open_checkpoint(path, max_bytes, max_config_bytes)
    try:
        config, manifest = parse_manifest(blobs[CONFIG_NAME].read_all(), max_config_bytes)
        weights = blobs[WEIGHTS_NAME]
        entries, _, header_length = parse_safetensors_header(weights, max_header_bytes)
        expected = expected_tensors(config)
        model_bytes = sum(math.prod(shape) * dtype.itemsize for shape, dtype in expected.values())
        check_limit(model_bytes, max_bytes, f"the model {config.to_dict()['architecture']} this config builds")
        match_tensors({n: (e.shape, e.dtype) for n, e in entries.items()}, expected)
        header = weights.read(0, 8 + header_length)
        data = weights.read_all()
        if data[:8 + header_length] != header:
            raise MalformedCheckpoint(f"{WEIGHTS_NAME} changed while being read")
        if digest is None:
            digest = canonical_sha256({CONFIG_NAME: blobs[CONFIG_NAME].read_all(), WEIGHTS_NAME: data})
    finally:
        for blob in blobs.values():
            blob.close()
    check_sha256(digest, expected_sha256, f"checkpoint {Path(path).name}")

    from safetensors import SafetensorError
    from safetensors.torch import load as load_safetensors

    try:
        tensors = load_safetensors(bytes(data))
    except (SafetensorError, ValueError, RuntimeError) as error:
        raise MalformedCheckpoint(f"{WEIGHTS_NAME}: {error}") from None
    del data
    match_tensors({n: (tuple(t.shape), t.dtype) for n, t in tensors.items()}, expected)
    for name, tensor in tensors.items():
        if (tensor.is_floating_point() or tensor.is_complex()) and not bool(torch.isfinite(tensor).all()):
            raise NonFiniteWeights(f"{WEIGHTS_NAME}: tensor {name!r} holds NaN or infinity")
    with torch.random.fork_rng(devices=[]):  # building initialises weights: leave the caller's RNG alone
        model = build_model(config)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as error:
        raise TensorMismatch(f"{WEIGHTS_NAME}: {str(error)[:500]}") from None
    model.eval()
    return LoadedCheckpoint(model=model, config=config, metadata=manifest, sha256=digest)
