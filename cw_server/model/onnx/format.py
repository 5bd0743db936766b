"""The `contactworld-onnx/1` checkpoint: a plain tar of config.json and ONNX graphs.

Members (any order in the archive; `write_archive` writes them in this order):

- `config.json`: {"format": "contactworld-onnx/1",
  "observations": {key: {"shape": [...], "dtype": "float32" | "uint8"}, ...} (the keys the
  encoder consumes, with exactly the shapes and dtypes the server renders),
  "action_dim": A, "latent_shape": [...] (one latent, without the batch axis),
  "planning_slice": null | [start, stop] (the part of the flattened latent the cost compares),
  "action_range": null | [A bounds in [0.05, 1]] (per dimension, the largest |action| the
  planner samples: cw_server.model.action_range), "task": null | task id,
  "provenance": {...}, "metrics": {...}} (the last five optional);
- `encoder.onnx`: one input per observation key, named as the key, (B, *shape) in its
  dtype -> `latent` (B, *latent_shape) float32;
- exactly one of `predictor.onnx`: `latent` (B, *L), `action` (B, A) -> `next_latent`
  (B, *L), rolled out step by step, or `rollout.onnx`: `latent` (B, *L), `actions`
  (B, H, A) -> `latents` (B, H, *L), one call for the whole horizon;
- optionally `cost.onnx`: `predicted` (B, P), `goal` (B, P) -> `cost` (B,), replacing the
  squared distance ||predicted - goal||^2 of the planning latents (P = the slice's length).

B (and H) are symbolic dimensions, so the server batches every candidate of every
environment into one call. The archive is read strictly, against the layout declared here,
by the reader every format shares (`cw_server.model.checkpoint.archive_reader`: no links,
devices, paths or other members; sizes known before reading); the graphs are judged by
`validate`.
Every refusal is a `CheckpointError` subclass, as for the reference format.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cw_client.shared.atomic import atomic_write
from cw_client.shared.checkpoint_archive import canonical_tar
from cw_client.shared.modalities import MODALITY_SPECS
from cw_server.model.action_range import ActionRangeError, parse_action_range
from cw_server.model.checkpoint import (
    CheckpointTooLarge,
    ChecksumMismatch,
    MalformedCheckpoint,
    UnsafeCheckpoint,
    UnsupportedCheckpoint,
)
from cw_server.model.checkpoint.archive_reader import (
    ArchiveLayout,
    is_plain_tar,
    peek_member,
    read_bounded,
    tar_members,
)

FORMAT = "contactworld-onnx/1"
CONFIG = "config.json"
ENCODER, PREDICTOR, ROLLOUT, COST = "encoder.onnx", "predictor.onnx", "rollout.onnx", "cost.onnx"
MEMBER_ORDER = (CONFIG, ENCODER, PREDICTOR, ROLLOUT, COST)
REQUIRED_KEYS = {"format", "observations", "action_dim", "latent_shape"}
OPTIONAL_KEYS = {"planning_slice", "action_range", "task", "provenance", "metrics"}
TASK_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")
MAX_LATENT_RANK = 4
MAX_LATENT_SIZE = 2**16  # elements of one latent
MAX_ACTION_DIM = 64


class SignatureMismatch(MalformedCheckpoint):
    """A graph's declared inputs or outputs do not match config.json (names, dtypes, shapes)."""


class CustomOperator(UnsafeCheckpoint):
    """An operator outside the standard ONNX set: a custom domain, a local function, an unknown op."""


class ExternalData(UnsafeCheckpoint):
    """A tensor whose data lives in a file (external data): the model would name a path to read."""


@dataclass(frozen=True)
class OnnxLimits:
    """What a submitted ONNX checkpoint may weigh; every limit is checked before the bytes behind it are used."""

    archive_bytes: int = 256 * 2**20
    config_bytes: int = 64 * 2**10
    graph_bytes: int = 128 * 2**20  # one .onnx member
    initializer_bytes: int = 64 * 2**20  # one tensor (initialiser or constant), from its declared shape
    total_initializer_bytes: int = 192 * 2**20  # all tensors of one graph
    nodes: int = 20_000  # nodes of one graph, subgraphs included


DEFAULT_LIMITS = OnnxLimits()


@dataclass(frozen=True)
class OnnxConfig:
    """config.json of an ONNX checkpoint, validated. `modalities` and `action_dim` are what
    the planner reads from any model's `config`."""

    observations: dict[str, tuple[tuple[int, ...], str]]  # key -> (shape, dtype name), in file order
    action_dim: int
    latent_shape: tuple[int, ...]
    planning_slice: tuple[int, int] | None = None
    action_range: tuple[float, ...] | None = None
    task: str | None = None
    manifest: dict = field(default_factory=dict, compare=False)  # the whole config.json

    @property
    def modalities(self) -> tuple[str, ...]:
        return tuple(self.observations)

    @property
    def latent_size(self) -> int:
        return math.prod(self.latent_shape)

    @property
    def planning_size(self) -> int:
        if self.planning_slice is None:
            return self.latent_size
        return self.planning_slice[1] - self.planning_slice[0]


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def strict_json(data: bytes, what: str) -> Any:
    """UTF-8 JSON without duplicate keys, NaN or Infinity; MalformedCheckpoint otherwise."""
    def pairs(items: list[tuple[str, Any]]) -> dict:
        result: dict = {}
        for key, value in items:
            if key in result:
                raise MalformedCheckpoint(f"{what}: duplicate key {key!r:.80}")
            result[key] = value
        return result

    def constant(name: str) -> Any:
        raise MalformedCheckpoint(f"{what}: {name} is not JSON")

    try:
        return json.loads(data.decode("utf-8"), object_pairs_hook=pairs, parse_constant=constant)
    except MalformedCheckpoint:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise MalformedCheckpoint(f"{what} is not valid UTF-8 JSON: {str(error)[:200]}") from None


def parse_config(data: bytes, limits: OnnxLimits = DEFAULT_LIMITS) -> OnnxConfig:
    """config.json's bytes -> OnnxConfig; every field typed and bounded."""
    if len(data) > limits.config_bytes:
        raise CheckpointTooLarge(f"{CONFIG} is {len(data)} bytes, above the limit of {limits.config_bytes}")
    manifest = strict_json(data, CONFIG)
    if not isinstance(manifest, dict):
        raise MalformedCheckpoint(f"{CONFIG} must hold a JSON object")
    if manifest.get("format") != FORMAT:
        raise UnsupportedCheckpoint(f"{CONFIG}: format {manifest.get('format')!r:.80} is not {FORMAT!r}")
    keys = set(manifest)
    unknown, missing = sorted(keys - REQUIRED_KEYS - OPTIONAL_KEYS), sorted(REQUIRED_KEYS - keys)
    if unknown or missing:
        raise MalformedCheckpoint(f"{CONFIG}: keys must be {sorted(REQUIRED_KEYS)} (+ optional "
                                  f"{sorted(OPTIONAL_KEYS)}); unknown {[k[:40] for k in unknown[:8]]}, "
                                  f"missing {missing}")
    observations = manifest["observations"]
    if not isinstance(observations, dict) or not observations:
        raise MalformedCheckpoint(f"{CONFIG}: observations must be a non-empty object of observation keys")
    parsed: dict[str, tuple[tuple[int, ...], str]] = {}
    for key, entry in observations.items():
        spec = MODALITY_SPECS.get(key)
        if spec is None:
            raise MalformedCheckpoint(f"{CONFIG}: unknown observation {key!r:.60}; known {sorted(MODALITY_SPECS)}")
        if not isinstance(entry, dict) or set(entry) != {"shape", "dtype"}:
            raise MalformedCheckpoint(f"{CONFIG}: observations.{key} must hold exactly shape and dtype")
        shape, dtype = entry["shape"], entry["dtype"]
        if shape != list(spec.shape) or dtype != spec.dtype.name:
            raise MalformedCheckpoint(f"{CONFIG}: observations.{key} is {shape!r:.60} {dtype!r:.20}; the server "
                                      f"renders {list(spec.shape)} {spec.dtype.name}")
        parsed[key] = (spec.shape, spec.dtype.name)
    action_dim = manifest["action_dim"]
    if not _is_int(action_dim) or not 1 <= action_dim <= MAX_ACTION_DIM:
        raise MalformedCheckpoint(f"{CONFIG}: action_dim must be an integer in [1, {MAX_ACTION_DIM}]; "
                                  f"got {action_dim!r:.40}")
    latent = manifest["latent_shape"]
    if (not isinstance(latent, list) or not 1 <= len(latent) <= MAX_LATENT_RANK
            or not all(_is_int(d) and d >= 1 for d in latent) or math.prod(latent) > MAX_LATENT_SIZE):
        raise MalformedCheckpoint(f"{CONFIG}: latent_shape must be 1 to {MAX_LATENT_RANK} positive integers with "
                                  f"at most {MAX_LATENT_SIZE} elements; got {latent!r:.80}")
    size = math.prod(latent)
    window = manifest.get("planning_slice")
    if window is not None and (not isinstance(window, list) or len(window) != 2 or not all(map(_is_int, window))
                               or not 0 <= window[0] < window[1] <= size):
        raise MalformedCheckpoint(f"{CONFIG}: planning_slice must be null or [start, stop] with "
                                  f"0 <= start < stop <= {size}; got {window!r:.80}")
    try:
        action_range = parse_action_range(manifest.get("action_range"), action_dim)
    except ActionRangeError as error:
        raise MalformedCheckpoint(f"{CONFIG}: {error}") from None
    task = manifest.get("task")
    if task is not None and (not isinstance(task, str) or not TASK_PATTERN.match(task)):
        raise MalformedCheckpoint(f"{CONFIG}: task must be null or a task id; got {task!r:.80}")
    for key in ("provenance", "metrics"):
        if manifest.get(key) is not None and not isinstance(manifest[key], dict):
            raise MalformedCheckpoint(f"{CONFIG}: {key} must be an object or null")
    return OnnxConfig(observations=parsed, action_dim=action_dim, latent_shape=tuple(latent),
                      planning_slice=None if window is None else (window[0], window[1]),
                      action_range=action_range, task=task, manifest=manifest)


def archive_layout(limits: OnnxLimits = DEFAULT_LIMITS) -> ArchiveLayout:
    """The members an ONNX checkpoint's tar may hold, each with its bound (see the module docstring)."""
    return ArchiveLayout(limits={name: limits.config_bytes if name == CONFIG else limits.graph_bytes
                                 for name in MEMBER_ORDER},
                         required=(CONFIG, ENCODER), max_members=len(MEMBER_ORDER),
                         holds=f"an ONNX checkpoint holds {CONFIG}, {ENCODER}, one of {PREDICTOR} / {ROLLOUT}, "
                               f"optionally {COST}")


def read_archive(path: str | os.PathLike, limits: OnnxLimits = DEFAULT_LIMITS, *,
                 expected_sha256: str | None = None) -> tuple[OnnxConfig, dict[str, bytes], str]:
    """(config, {member: bytes}, sha256 of the archive) of the ONNX checkpoint tar at PATH."""
    path = Path(path)
    where = f"ONNX checkpoint {path.name}"
    if path.is_dir():
        raise UnsupportedCheckpoint(f"{where} is a folder; ONNX checkpoints are submitted as one plain tar")
    data = read_bounded(path, limits.archive_bytes, where)
    digest = hashlib.sha256(data).hexdigest()
    if expected_sha256 is not None and digest != expected_sha256.strip().lower():
        raise ChecksumMismatch(f"{where}: sha256 {digest} does not match the expected {expected_sha256:.64}")
    if not is_plain_tar(data):
        raise UnsupportedCheckpoint(f"{where} is not an uncompressed tar archive")
    members = tar_members(data, where, archive_layout(limits))
    if (PREDICTOR in members) == (ROLLOUT in members):
        raise MalformedCheckpoint(f"{where} must hold exactly one of {PREDICTOR} and {ROLLOUT}")
    return parse_config(members[CONFIG], limits), members, digest


def archive_bytes(manifest: dict, graphs: dict[str, bytes]) -> bytes:
    """The canonical archive of MANIFEST (config.json's content) and GRAPHS: uncompressed
    ustar, members in MEMBER_ORDER with fixed metadata, so a model always packs to the same bytes."""
    text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False, ensure_ascii=False) + "\n"
    return canonical_tar({CONFIG: text.encode("utf-8"), **graphs}, MEMBER_ORDER)


def write_archive(path: str | os.PathLike, manifest: dict, graphs: dict[str, bytes]) -> str:
    """Write the canonical archive (see `archive_bytes`) to PATH atomically; returns its sha256."""
    data = archive_bytes(manifest, graphs)
    atomic_write(path, data)
    return hashlib.sha256(data).hexdigest()


def peek_format(path: str | os.PathLike, limits: OnnxLimits = DEFAULT_LIMITS) -> str | None:
    """The `format` field of the config.json inside the tar at PATH, or None when PATH is
    not a readable tar holding a bounded config.json (the caller's own loader then says why).
    Reads tar headers and at most `limits.config_bytes`; nothing is extracted."""
    data = peek_member(path, CONFIG, limits.config_bytes, len(MEMBER_ORDER))
    if data is None:
        return None
    try:
        manifest = json.loads(data)
    except (ValueError, UnicodeError, RecursionError):
        return None
    return manifest.get("format") if isinstance(manifest, dict) else None
