"""Writing checkpoints: a folder saved atomically, packed into the canonical tar, unpacked.

The canonical archive is an uncompressed ustar of config.json then model.safetensors with
fixed metadata, so one folder always packs to the same bytes and its digest is stable.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch

from cw_client.shared.atomic import atomic_write, fsync_directory
from cw_client.shared.checkpoint_archive import canonical_tar
from cw_server import provenance as software
from cw_server.model.checkpoint.archive import read_archive, read_folder_members
from cw_server.model.checkpoint.digest import check_sha256
from cw_server.model.checkpoint.format import (
    CONFIG_NAME,
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_CONFIG_BYTES,
    FORMAT,
    FORMAT_VERSION,
    MEMBERS,
    TASK_PATTERN,
    WEIGHTS_NAME,
)
from cw_server.model.checkpoint.load import expected_tensors, load_checkpoint, match_tensors
from cw_server.model.config import ModelConfig


def _model_of(model: torch.nn.Module) -> ModelConfig:
    config = getattr(model, "config", None)
    if not isinstance(config, ModelConfig):
        raise TypeError("save_checkpoint needs a WorldModel (a module with a ModelConfig `config`)")
    return config


def default_provenance() -> dict:
    """What save_checkpoint records unless the caller gives it: time and software versions."""
    return {
        "created": software.now(),
        "code_version": software.code_version(),
        "git_commit": software.git_commit(),
        "torch": torch.__version__,
        "safetensors": software.package_version("safetensors"),
    }


def _canonical_json(data: Any, what: str) -> bytes:
    try:
        text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False, ensure_ascii=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what} must be JSON (finite numbers, string keys): {error}") from None
    return (text + "\n").encode("utf-8")


def _write_file(path: Path, data: bytes) -> None:
    """A new file inside a folder that is renamed into place afterwards (so no temp of its own)."""
    with open(path, "xb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _write_folder(directory: Path, files: dict[str, bytes]) -> None:
    """Put a folder holding FILES at DIRECTORY in one rename, so a reader or a crash sees the
    old folder or the whole new one: it is built beside DIRECTORY and fsynced first; a
    non-empty DIRECTORY is moved aside, put back if the rename fails and deleted after it."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", suffix=".tmp", dir=directory.parent))
    trash = None
    try:
        for name, data in files.items():
            _write_file(temp / name, data)
        os.chmod(temp, 0o755)
        fsync_directory(temp)
        if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
            trash = directory.parent / f".{directory.name}.{os.getpid()}.old"
            os.replace(directory, trash)
        os.replace(temp, directory)  # atomic; an empty directory is replaced
        fsync_directory(directory.parent)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        if trash is not None and not directory.exists():
            os.replace(trash, directory)
        raise
    if trash is not None and trash.is_dir():
        shutil.rmtree(trash, ignore_errors=True)
    elif trash is not None:
        trash.unlink(missing_ok=True)


def save_checkpoint(model: torch.nn.Module, directory: str | os.PathLike, provenance: dict,
                    task: str | None = None, *, metrics: dict | None = None, overwrite: bool = False) -> Path:
    """Write MODEL's checkpoint folder DIRECTORY atomically (a temp folder renamed into place).

    PROVENANCE (training data path / manifest hash, steps, seed, ...) is completed with the
    creation time and software versions where it lacks them. An existing non-empty DIRECTORY
    is refused unless OVERWRITE. Returns DIRECTORY.
    """
    config = _model_of(model)
    if not isinstance(provenance, dict):
        raise TypeError("provenance must be a dict")
    if task is not None and (not isinstance(task, str) or not TASK_PATTERN.match(task)):
        raise ValueError(f"task must be a task id such as 'insertion_usb'; got {task!r}")
    if metrics is not None and not isinstance(metrics, dict):
        raise TypeError("metrics must be a dict or None")
    state = {name: t.detach().to("cpu").contiguous().clone() for name, t in model.state_dict().items()}
    expected = expected_tensors(config)
    match_tensors({n: (tuple(t.shape), t.dtype) for n, t in state.items()}, expected, TypeError)
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"tensor {name!r} holds NaN or infinity; refusing to save it")
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": config.to_dict(),
        "task": task,
        "provenance": {**default_provenance(), **provenance},
    }
    if metrics is not None:
        manifest["metrics"] = metrics
    config_bytes = _canonical_json(manifest, "provenance and metrics")
    if len(config_bytes) > DEFAULT_MAX_CONFIG_BYTES:
        raise ValueError(f"config.json would be {len(config_bytes)} bytes (limit {DEFAULT_MAX_CONFIG_BYTES})")
    from safetensors.torch import save as save_safetensors

    weights = save_safetensors(state, metadata={"format": "pt"})

    directory = Path(directory)
    if directory.exists() and not overwrite and (not directory.is_dir() or any(directory.iterdir())):
        raise FileExistsError(f"{directory} exists; pass overwrite=True to replace it")
    _write_folder(directory, {WEIGHTS_NAME: weights, CONFIG_NAME: config_bytes})
    return directory


def pack_checkpoint(directory: str | os.PathLike, archive_path: str | os.PathLike, *, validate: bool = True,
                    max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """Write checkpoint folder DIRECTORY as one archive (atomically); returns its sha256.

    The archive is an uncompressed ustar with exactly config.json then model.safetensors and
    fixed metadata, so one folder always packs to the same bytes. VALIDATE loads the folder
    first, so an archive that packs is one the server loads.
    """
    directory, archive_path = Path(directory), Path(archive_path)
    if validate:
        load_checkpoint(directory, max_bytes)
    members = read_folder_members(directory, max_bytes, DEFAULT_MAX_CONFIG_BYTES)
    data = canonical_tar(members)
    atomic_write(archive_path, data)
    return hashlib.sha256(data).hexdigest()


def unpack_checkpoint(archive_path: str | os.PathLike, directory: str | os.PathLike, *,
                      expected_sha256: str | None = None, max_bytes: int = DEFAULT_MAX_BYTES) -> Path:
    """Extract checkpoint archive ARCHIVE_PATH into the new folder DIRECTORY (atomically).

    Only config.json and model.safetensors are ever written, from bytes held in memory: the
    archive's paths, links and modes are never used. The same archive checks as
    load_checkpoint apply; EXPECTED_SHA256, when given, is checked first. Returns DIRECTORY.
    """
    archive_path, directory = Path(archive_path), Path(directory)
    members, digest = read_archive(archive_path, max_bytes, DEFAULT_MAX_CONFIG_BYTES)
    check_sha256(digest, expected_sha256, f"checkpoint archive {archive_path.name}")
    if directory.exists():
        raise FileExistsError(f"{directory} exists; unpack into a new folder")
    _write_folder(directory, {name: members[name] for name in MEMBERS})
    return directory
