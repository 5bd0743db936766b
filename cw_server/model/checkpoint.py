"""World-model checkpoints that strangers may submit: numbers and a manifest, never code.

A checkpoint is a folder, or one archive of it, holding exactly two files:

- `model.safetensors`: the `WorldModel` state dict (weights and normalisation buffers);
- `config.json`: {"format": "contactworld-checkpoint", "format_version": 1,
  "model": ModelConfig.to_dict(), "task": task id or null, "provenance": {...},
  "metrics": {...} (optional)}.

Loading never unpickles and never runs submitted code (PyTorch's security policy calls a
pickled model a program; `torch.load(weights_only=True)` has been bypassed, TorchScript and
`.pt2` fall back to pickle). The server builds the architecture the manifest names from its
own code and fills it with tensors read by safetensors, after checking, in this order:

1. names: refused pickle-like names (`.pt .pth .pkl .ckpt .pt2 .bin ...`) before any read;
2. sizes from the file system or the archive's member headers (file <= max_bytes,
   config.json <= max_config_bytes) before reading a file;
3. the container: a folder with exactly the two files (regular files, no links), or an
   uncompressed tar / stored zip whose members are exactly the two files (no absolute
   paths, '..', links, devices, sparse members, duplicates or other members); pickle,
   PyTorch/TorchScript zips and numpy files are recognised by their bytes and refused;
4. config.json: strict UTF-8 JSON (no duplicate keys, NaN or Infinity), known format and
   version, known architecture and config version, typed and bounded model fields;
5. the safetensors header, parsed here before the data is read or any tensor allocated:
   little-endian u64 length <= max_header_bytes, a JSON object of tensor entries
   {dtype, shape, data_offsets} (only `__metadata__`, a flat str->str map, besides),
   offsets contiguous and covering the data exactly, byte counts matching shape x dtype;
6. the header against the architecture, built on the meta device (no memory): the same
   tensor names, shapes and dtypes, and a model no larger than max_bytes;
7. the data: safetensors.torch.load on the bytes already read, all floats finite, then a
   strict `load_state_dict` into a freshly built model, put in eval mode.

Every refusal is a `CheckpointError` subclass: `UnsupportedCheckpoint` (not a format this
server reads), `MalformedCheckpoint` (a checkpoint that is wrong; `TensorMismatch` and
`NonFiniteWeights` below it), `UnsafeCheckpoint` (pickles, code, path or link tricks),
`CheckpointTooLarge` and `ChecksumMismatch`.

The sha256 of a checkpoint is that of its archive's bytes; for a folder, that of the
canonical archive `pack_checkpoint` writes from it (deterministic uncompressed tar), so a
folder and its packed archive have the same digest.
"""
from __future__ import annotations

import hashlib
import hmac
import io
import json
import math
import os
import re
import shutil
import stat
import struct
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path, PurePosixPath
from typing import Any

import torch

from cw_server import provenance
from cw_server.model.config import ARCHITECTURE, CONFIG_VERSION, ConfigError, ModelConfig

FORMAT = "contactworld-checkpoint"
FORMAT_VERSION = 1
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
MEMBERS = (CONFIG_NAME, WEIGHTS_NAME)  # canonical archive order

DEFAULT_MAX_BYTES = 256 * 2**20  # archive, weights file and the model's tensors
DEFAULT_MAX_CONFIG_BYTES = 64 * 2**10
DEFAULT_MAX_HEADER_BYTES = 2**20  # safetensors JSON header

MANIFEST_KEYS = {"format", "format_version", "model", "task", "provenance"}
OPTIONAL_MANIFEST_KEYS = {"metrics"}
TASK_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")
MAX_CONFIG_INT = 2**16
MAX_CONFIG_TUPLE = 16
MAX_METADATA_ENTRIES = 64
MAX_DIRECTORY_ENTRIES = 64
MAX_ARCHIVE_MEMBERS = 16

# Names of files that hold pickles or code: refused wherever they appear, before reading.
UNSAFE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".pt2", ".bin", ".joblib", ".dill",
                   ".torchscript", ".jit", ".mar", ".h5", ".keras")
# Members that mark PyTorch zip checkpoints, TorchScript and torch.export (.pt2) archives.
TORCH_MARKERS = ("data.pkl", "constants.pkl", "code", "archive_format", "byteorder", ".data", "serialized_model.json",
                 "version")

SAFETENSORS_DTYPES: dict[str, torch.dtype] = {
    "F64": torch.float64, "F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16,
    "I64": torch.int64, "I32": torch.int32, "I16": torch.int16, "I8": torch.int8, "U8": torch.uint8,
    "BOOL": torch.bool,
}
DTYPE_NAMES = {dtype: name for name, dtype in SAFETENSORS_DTYPES.items()}

ZIP_MAGIC = b"PK\x03\x04"
NUMPY_MAGIC = b"\x93NUMPY"
COMPRESSED_MAGIC = {b"\x1f\x8b": "gzip", b"BZh": "bzip2", b"\xfd7zXZ\x00": "xz", b"\x28\xb5\x2f\xfd": "zstd",
                    b"7z\xbc\xaf\x27\x1c": "7z", b"Rar!": "rar"}
PICKLE_OPCODES_0 = b"(]}cI" + b"SVLFN"  # first opcodes of protocol 0/1 pickles (heuristic)


# --- errors -------------------------------------------------------------------------------


class CheckpointError(ValueError):
    """A checkpoint this server refuses to load."""


class UnsupportedCheckpoint(CheckpointError):
    """Not a format, version or architecture this server reads."""


class MalformedCheckpoint(CheckpointError):
    """A checkpoint of the right kind whose contents are wrong."""


class TensorMismatch(MalformedCheckpoint):
    """Missing or extra tensors, or tensors of the wrong shape or dtype."""


class NonFiniteWeights(MalformedCheckpoint):
    """A tensor holds NaN or infinity."""


class UnsafeCheckpoint(CheckpointError):
    """Pickles, code, or archive tricks (absolute paths, '..', links, devices, duplicates)."""


class CheckpointTooLarge(CheckpointError):
    """A file, header or model above the configured limit; refused before reading it."""


class ChecksumMismatch(CheckpointError):
    """The bytes do not have the expected sha256."""


@dataclass(frozen=True)
class LoadedCheckpoint:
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


# --- the architecture ---------------------------------------------------------------------


def build_model(config: ModelConfig) -> torch.nn.Module:
    """The server-owned architecture a config names (the one place a model is built)."""
    from cw_server.model.world_model import WorldModel  # lazy: torch model code loads on demand

    return WorldModel(config)


def expected_tensors(config: ModelConfig) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """Name -> (shape, dtype) of every tensor a checkpoint of CONFIG stores; allocates nothing."""
    try:
        with torch.device("meta"):
            model = build_model(config)
    except (ConfigError, ValueError, TypeError, RuntimeError) as error:
        raise MalformedCheckpoint(f"model config builds no model: {error}") from None
    return {name: (tuple(t.shape), t.dtype) for name, t in model.state_dict().items()}


def _model_of(model: torch.nn.Module) -> ModelConfig:
    config = getattr(model, "config", None)
    if not isinstance(config, ModelConfig):
        raise TypeError("save_checkpoint needs a WorldModel (a module with a ModelConfig `config`)")
    return config


# --- saving -------------------------------------------------------------------------------


def default_provenance() -> dict:
    """What save_checkpoint records unless the caller gives it: time and software versions."""
    return {
        "created": provenance.now(),
        "code_version": provenance.code_version(),
        "git_commit": provenance.git("rev-parse", "HEAD"),
        "torch": torch.__version__,
        "safetensors": provenance.package_version("safetensors"),
    }


def _canonical_json(data: Any, what: str) -> bytes:
    try:
        text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False, ensure_ascii=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what} must be JSON (finite numbers, string keys): {error}") from None
    return (text + "\n").encode("utf-8")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_file(path: Path, data: bytes) -> None:
    with open(path, "xb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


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
    _match_tensors({n: (tuple(t.shape), t.dtype) for n, t in state.items()}, expected, TypeError)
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
    directory.parent.mkdir(parents=True, exist_ok=True)
    if directory.exists() and not overwrite and (not directory.is_dir() or any(directory.iterdir())):
        raise FileExistsError(f"{directory} exists; pass overwrite=True to replace it")
    temp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", suffix=".tmp", dir=directory.parent))
    trash = None
    try:
        _write_file(temp / WEIGHTS_NAME, weights)
        _write_file(temp / CONFIG_NAME, config_bytes)
        os.chmod(temp, 0o755)
        _fsync_dir(temp)
        if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
            trash = directory.parent / f".{directory.name}.{os.getpid()}.old"
            os.replace(directory, trash)
        os.replace(temp, directory)  # atomic; an empty directory is replaced
        _fsync_dir(directory.parent)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        if trash is not None and not directory.exists():
            os.replace(trash, directory)
        raise
    if trash is not None and trash.is_dir():
        shutil.rmtree(trash, ignore_errors=True)
    elif trash is not None:
        trash.unlink(missing_ok=True)
    return directory


# --- reading the container ----------------------------------------------------------------


def _unsafe_name(name: str) -> str | None:
    """Why NAME (a file or member name) marks a pickle or code, else None."""
    parts = [p for p in re.split(r"[/\\]", name) if p]
    lowered = [p.lower() for p in parts]
    for part in lowered:
        if part.endswith(UNSAFE_SUFFIXES):
            return f"{name!r} names a pickle or program file ({os.path.splitext(part)[1]})"
        if part in TORCH_MARKERS:
            return f"{name!r} marks a PyTorch / TorchScript / torch.export archive, which hold pickles"
    return None


def _check_member_name(name: str, where: str) -> None:
    """Unsafe paths and pickle names raise UnsafeCheckpoint; other unexpected names Malformed."""
    if not name or "\x00" in name:
        raise UnsafeCheckpoint(f"{where}: empty or NUL in member name {name!r}")
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or PurePosixPath(name).is_absolute():
        raise UnsafeCheckpoint(f"{where}: absolute member path {name!r}")
    if ".." in re.split(r"[/\\]", name):
        raise UnsafeCheckpoint(f"{where}: member path {name!r} climbs out with '..'")
    reason = _unsafe_name(name)
    if reason:
        raise UnsafeCheckpoint(f"{where}: {reason}")
    if name not in MEMBERS:
        raise MalformedCheckpoint(f"{where}: unexpected member {name!r}; a checkpoint holds exactly {list(MEMBERS)}")


def _read_exact(f, size: int, what: str) -> bytes:
    data = f.read(size + 1)
    if len(data) != size:
        raise MalformedCheckpoint(f"{what} changed size while being read")
    return data


class _Blob:
    """A checkpoint file: its size, known before reading, and bounded reads."""

    def __init__(self, name: str, size: int, data: bytes | None = None, file=None) -> None:
        self.name, self.size, self._data, self._file = name, size, data, file

    def read(self, start: int, count: int) -> bytes:
        if self._data is not None:
            return self._data[start:start + count]
        self._file.seek(start)
        return self._file.read(count)

    def read_all(self) -> bytes:
        if self._data is None:
            self._file.seek(0)
            self._data = _read_exact(self._file, self.size, self.name)
        return self._data

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _open_regular(path: Path, where: str):
    """Open PATH without following a link; refuse anything but a regular file."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError as error:
        if os.path.islink(path):
            raise UnsafeCheckpoint(f"{where}: {path.name} is a symbolic link") from None
        raise MalformedCheckpoint(f"{where}: cannot open {path.name}: {error.strerror}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        if stat.S_ISDIR(info.st_mode):
            raise MalformedCheckpoint(f"{where}: {path.name} is a directory, not a file")
        raise UnsafeCheckpoint(f"{where}: {path.name} is not a regular file (device, fifo or socket)")
    return os.fdopen(fd, "rb"), info.st_size


def _limit(size: int, limit: int, what: str) -> None:
    if size > limit:
        raise CheckpointTooLarge(f"{what} is {size} bytes, above the limit of {limit}; not read")


def _member_limit(name: str, max_bytes: int, max_config_bytes: int) -> int:
    return max_config_bytes if name == CONFIG_NAME else max_bytes


def _folder_blobs(path: Path, max_bytes: int, max_config_bytes: int) -> dict[str, _Blob]:
    where = f"checkpoint folder {path}"
    names = []
    with os.scandir(path) as entries:
        for entry in entries:
            names.append(entry.name)
            if len(names) > MAX_DIRECTORY_ENTRIES:
                raise MalformedCheckpoint(f"{where} holds more than {MAX_DIRECTORY_ENTRIES} entries")
    for name in sorted(names, key=lambda n: (_unsafe_name(n) is None, n)):  # pickle names reported first
        _check_member_name(name, where)
        if os.path.islink(path / name):
            raise UnsafeCheckpoint(f"{where}: {name} is a symbolic link")
    missing = [n for n in MEMBERS if n not in names]
    if missing:
        raise MalformedCheckpoint(f"{where} lacks {missing}; a checkpoint holds exactly {list(MEMBERS)}")
    blobs: dict[str, _Blob] = {}
    try:
        for name in MEMBERS:
            f, size = _open_regular(path / name, where)
            blobs[name] = _Blob(name, size, file=f)
            _limit(size, _member_limit(name, max_bytes, max_config_bytes), f"{where}: {name}")
    except BaseException:
        for blob in blobs.values():
            blob.close()
        raise
    return blobs


def _sniff_numpy(data: bytes, what: str) -> CheckpointError:
    import numpy as np

    try:
        f = io.BytesIO(data)
        version = np.lib.format.read_magic(f)
        header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        _, _, dtype = header(f)  # parsed with ast.literal_eval: no pickle
    except Exception:  # noqa: BLE001 - any failure is just "not safetensors"
        return MalformedCheckpoint(f"{what} is a damaged numpy file, not safetensors")
    if dtype.hasobject:
        return UnsafeCheckpoint(f"{what} is a numpy array of object dtype, which holds pickles")
    return UnsupportedCheckpoint(f"{what} is a numpy array; weights must be safetensors")


def _looks_like_old_pickle(data: bytes) -> bool:
    """Protocol 0/1 pickles: a known first opcode and the STOP opcode '.' last."""
    return len(data) >= 2 and data[:1] in [bytes([b]) for b in PICKLE_OPCODES_0] and data.rstrip(b"\n")[-1:] == b"."


def _sniff_zip(data: bytes, what: str) -> CheckpointError | None:
    """A refusal when a zip's member names mark pickles or numpy object arrays, else None."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            infos = zf.infolist()
            for index, info in enumerate(infos):
                if info.filename.lower().endswith(".npy") and index < MAX_ARCHIVE_MEMBERS:
                    with zf.open(info) as member:  # at most 64 KiB decompressed: the npy header
                        error = _sniff_numpy(member.read(2**16), f"{what}: {info.filename}")
                    if isinstance(error, UnsafeCheckpoint):
                        return error
                reason = _unsafe_name(info.filename)
                if reason:
                    return UnsafeCheckpoint(f"{what}: {reason}")
            if any(i.filename.lower().endswith(".npy") for i in infos):
                return UnsupportedCheckpoint(f"{what} is a numpy .npz archive; weights must be safetensors")
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, NotImplementedError,
            RuntimeError, struct.error):
        return None  # a damaged zip: _archive_members_zip says what is wrong
    return None


def _archive_members_tar(data: bytes, where: str, max_bytes: int, max_config_bytes: int) -> dict[str, bytes]:
    members: dict[str, bytes] = {}
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as tf:
            count = 0
            while True:
                info = tf.next()
                if info is None:
                    break
                count += 1
                if count > MAX_ARCHIVE_MEMBERS:
                    raise MalformedCheckpoint(f"{where} holds more than {MAX_ARCHIVE_MEMBERS} members")
                name = info.name
                if info.issym() or info.islnk():
                    raise UnsafeCheckpoint(f"{where}: member {name!r} is a link")
                if info.ischr() or info.isblk() or info.isfifo() or info.isdev():
                    raise UnsafeCheckpoint(f"{where}: member {name!r} is a device or fifo")
                if info.issparse():
                    raise UnsafeCheckpoint(f"{where}: member {name!r} is a sparse file")
                _check_member_name(name.rstrip("/") if info.isdir() else name, where)
                if info.isdir() or not info.isreg():
                    raise MalformedCheckpoint(f"{where}: member {name!r} is not a regular file")
                if name in members:
                    raise UnsafeCheckpoint(f"{where}: duplicate member {name!r}")
                _limit(info.size, _member_limit(name, max_bytes, max_config_bytes), f"{where}: {name}")
                member = tf.extractfile(info)
                content = member.read(info.size + 1)
                if len(content) != info.size:
                    raise MalformedCheckpoint(f"{where}: member {name!r} is truncated")
                members[name] = content
            end = tf.offset
    except CheckpointError:
        raise
    except (tarfile.TarError, ValueError, OSError, EOFError, UnicodeError) as error:
        raise MalformedCheckpoint(f"{where} is not a valid tar archive: {error}") from None
    if data[end:].strip(b"\x00"):
        raise MalformedCheckpoint(f"{where} has data after the end of the tar archive")
    return members


def _archive_members_zip(data: bytes, where: str, max_bytes: int, max_config_bytes: int) -> dict[str, bytes]:
    members: dict[str, bytes] = {}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            infos = zf.infolist()
            if len(infos) > MAX_ARCHIVE_MEMBERS:
                raise MalformedCheckpoint(f"{where} holds more than {MAX_ARCHIVE_MEMBERS} members")
            names = [info.filename for info in infos]
            for info in sorted(infos, key=lambda i: _unsafe_name(i.filename) is None):  # pickle names first
                name = info.filename
                mode = info.external_attr >> 16
                if stat.S_ISLNK(mode):
                    raise UnsafeCheckpoint(f"{where}: member {name!r} is a symbolic link")
                if stat.S_IFMT(mode) not in (0, stat.S_IFREG, stat.S_IFDIR):
                    raise UnsafeCheckpoint(f"{where}: member {name!r} is a device or fifo")
                _check_member_name(name.rstrip("/") if info.is_dir() else name, where)
                if info.is_dir():
                    raise MalformedCheckpoint(f"{where}: member {name!r} is a directory")
                if names.count(name) > 1:
                    raise UnsafeCheckpoint(f"{where}: duplicate member {name!r}")
            for info in infos:
                name = info.filename
                if info.flag_bits & 0x1:
                    raise UnsupportedCheckpoint(f"{where}: member {name!r} is encrypted")
                if info.compress_type != zipfile.ZIP_STORED or info.compress_size != info.file_size:
                    raise UnsupportedCheckpoint(f"{where}: member {name!r} is compressed; store members "
                                                "uncompressed (zip -0) or use pack_checkpoint's tar")
                _limit(info.file_size, _member_limit(name, max_bytes, max_config_bytes), f"{where}: {name}")
                with zf.open(info) as member:  # checks the local header's name and the CRC
                    content = member.read(info.file_size + 1)
                if len(content) != info.file_size:
                    raise MalformedCheckpoint(f"{where}: member {name!r} is truncated")
                members[name] = content
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError, ValueError, RuntimeError,
            OSError, struct.error) as error:
        raise MalformedCheckpoint(f"{where} is not a valid zip archive: {error}") from None
    return members


def _read_archive(path: Path, max_bytes: int, max_config_bytes: int) -> tuple[dict[str, bytes], str]:
    """The two members of archive PATH, and the sha256 of its bytes."""
    where = f"checkpoint archive {path.name}"
    reason = _unsafe_name(path.name)
    if reason:
        raise UnsafeCheckpoint(f"{where}: {reason}; checkpoints are safetensors + config.json")
    f, size = _open_regular(path, where)
    with f:
        _limit(size, max_bytes, where)
        data = _read_exact(f, size, where)
    digest = hashlib.sha256(data).hexdigest()
    for magic, kind in COMPRESSED_MAGIC.items():
        if data.startswith(magic):
            raise UnsupportedCheckpoint(f"{where} is {kind}-compressed; archives must be uncompressed tar or zip")
    if data[:1] == b"\x80" and data[1:2] in (b"\x01", b"\x02", b"\x03", b"\x04", b"\x05"):
        raise UnsafeCheckpoint(f"{where} is a pickle (protocol {data[1]}); pickles run code when loaded")
    if data.startswith(NUMPY_MAGIC):
        raise _sniff_numpy(data, where)
    if data.startswith(ZIP_MAGIC):
        error = _sniff_zip(data, where)
        if error is not None:
            raise error
        members = _archive_members_zip(data, where, max_bytes, max_config_bytes)
    elif data[257:262] == b"ustar":
        members = _archive_members_tar(data, where, max_bytes, max_config_bytes)
    elif _looks_like_old_pickle(data):
        raise UnsafeCheckpoint(f"{where} looks like a protocol-0/1 pickle; pickles run code when loaded")
    elif len(data) > 8 and data[8:9] == b"{":
        raise UnsupportedCheckpoint(f"{where} is a bare safetensors file; a checkpoint also needs config.json "
                                    "(save_checkpoint + pack_checkpoint)")
    else:
        raise UnsupportedCheckpoint(f"{where} is neither a checkpoint folder nor an uncompressed tar or zip archive")
    missing = [n for n in MEMBERS if n not in members]
    if missing:
        raise MalformedCheckpoint(f"{where} lacks {missing}; a checkpoint holds exactly {list(MEMBERS)}")
    return members, digest


def _open_checkpoint(path: str | os.PathLike, max_bytes: int,
                     max_config_bytes: int) -> tuple[dict[str, _Blob], str | None]:
    """The two files of the checkpoint at PATH, and the archive's sha256 (None for a folder)."""
    path = Path(path)
    if path.is_dir():
        return _folder_blobs(path, max_bytes, max_config_bytes), None
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    members, digest = _read_archive(path, max_bytes, max_config_bytes)
    return {name: _Blob(name, len(data), data=data) for name, data in members.items()}, digest


# --- config.json --------------------------------------------------------------------------


def _strict_json(data: bytes, what: str) -> Any:
    def pairs(items):
        result = {}
        for key, value in items:
            if key in result:
                raise MalformedCheckpoint(f"{what}: duplicate key {key!r}")
            result[key] = value
        return result

    def constant(name):
        raise MalformedCheckpoint(f"{what}: {name} is not JSON")

    try:
        text = data.decode("utf-8")
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant)
    except MalformedCheckpoint:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise MalformedCheckpoint(f"{what} is not valid UTF-8 JSON: {str(error)[:200]}") from None


_FIELD_KINDS = {"str": str, "int": int, "bool": bool, "tuple[str, ...]": (tuple, str), "tuple[int, ...]": (tuple, int)}


def _check_model_fields(model: dict) -> None:
    """Types and sizes of the model config's fields (bounds the model before it is built)."""
    kinds = {f.name: f.type for f in fields(ModelConfig)}
    for name, value in model.items():
        kind = _FIELD_KINDS.get(kinds.get(name))
        if kind is None:
            continue  # unknown fields: ModelConfig.from_dict names them
        if isinstance(kind, tuple):
            item = kind[1]
            ok = (isinstance(value, list) and 1 <= len(value) <= MAX_CONFIG_TUPLE
                  and all(isinstance(v, item) and not isinstance(v, bool) for v in value))
            if ok and item is int:
                ok = all(1 <= v <= MAX_CONFIG_INT for v in value)
            if not ok:
                raise MalformedCheckpoint(f"config.json: model.{name} must be a list of 1 to {MAX_CONFIG_TUPLE} "
                                          f"{'positive integers' if item is int else 'strings'}; got {value!r:.100}")
        elif kind is int:
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_CONFIG_INT:
                raise MalformedCheckpoint(f"config.json: model.{name} must be an integer in [1, {MAX_CONFIG_INT}]; "
                                          f"got {value!r:.100}")
        elif not isinstance(value, kind):
            raise MalformedCheckpoint(f"config.json: model.{name} must be a {kind.__name__}; got {value!r:.100}")


def parse_manifest(data: bytes, max_config_bytes: int = DEFAULT_MAX_CONFIG_BYTES) -> tuple[ModelConfig, dict]:
    """config.json's bytes -> (ModelConfig, the manifest dict), strictly validated."""
    _limit(len(data), max_config_bytes, CONFIG_NAME)
    manifest = _strict_json(data, CONFIG_NAME)
    if not isinstance(manifest, dict):
        raise MalformedCheckpoint("config.json must hold a JSON object")
    if manifest.get("format") != FORMAT:
        raise UnsupportedCheckpoint(f"config.json: format {manifest.get('format')!r:.80} is not {FORMAT!r}")
    version = manifest.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        newer = isinstance(version, int) and not isinstance(version, bool) and version > FORMAT_VERSION
        raise UnsupportedCheckpoint(f"config.json: format_version {version!r:.40} "
                                    f"{'is newer than' if newer else 'is not'} the version this server reads "
                                    f"({FORMAT_VERSION})")
    keys = set(manifest)
    unknown, missing = sorted(keys - MANIFEST_KEYS - OPTIONAL_MANIFEST_KEYS), sorted(MANIFEST_KEYS - keys)
    if unknown or missing:
        raise MalformedCheckpoint(f"config.json: keys must be {sorted(MANIFEST_KEYS)} (+ optional "
                                  f"{sorted(OPTIONAL_MANIFEST_KEYS)}); unknown {unknown}, missing {missing}")
    model = manifest["model"]
    if not isinstance(model, dict):
        raise MalformedCheckpoint("config.json: model must be an object")
    if model.get("architecture") != ARCHITECTURE:
        raise UnsupportedCheckpoint(f"config.json: architecture {model.get('architecture')!r:.80} is unknown; "
                                    f"this server builds {ARCHITECTURE!r}")
    cversion = model.get("config_version")
    if not isinstance(cversion, int) or isinstance(cversion, bool) or cversion != CONFIG_VERSION:
        raise UnsupportedCheckpoint(f"config.json: model config_version {cversion!r:.40} is not the version "
                                    f"this server reads ({CONFIG_VERSION})")
    _check_model_fields(model)
    try:
        config = ModelConfig.from_dict(model)
    except ConfigError as error:
        raise MalformedCheckpoint(f"config.json: {error}") from None
    task = manifest["task"]
    if task is not None and (not isinstance(task, str) or not TASK_PATTERN.match(task)):
        raise MalformedCheckpoint(f"config.json: task must be null or a task id; got {task!r:.80}")
    if not isinstance(manifest["provenance"], dict):
        raise MalformedCheckpoint("config.json: provenance must be an object")
    if manifest.get("metrics") is not None and not isinstance(manifest["metrics"], dict):
        raise MalformedCheckpoint("config.json: metrics must be an object or null")
    return config, manifest


# --- model.safetensors --------------------------------------------------------------------


@dataclass(frozen=True)
class TensorEntry:
    dtype: torch.dtype
    shape: tuple[int, ...]
    begin: int
    end: int


def _sniff_weights(prefix: bytes, size: int, what: str) -> None:
    """Refuse a weights file that is a pickle, zip or numpy file before reading it as safetensors."""
    if prefix.startswith(ZIP_MAGIC):
        raise UnsafeCheckpoint(f"{what} is a zip archive (PyTorch and TorchScript checkpoints are zips of pickles), "
                               "not safetensors")
    if prefix.startswith(NUMPY_MAGIC):
        raise _sniff_numpy(prefix, what)
    length = struct.unpack("<Q", prefix[:8])[0] if len(prefix) >= 8 else None
    plausible = length is not None and prefix[8:9] == b"{" and length <= size - 8
    if prefix[:1] == b"\x80" and prefix[1:2] in (b"\x01", b"\x02", b"\x03", b"\x04", b"\x05") and not plausible:
        raise UnsafeCheckpoint(f"{what} is a pickle (protocol {prefix[1]}), not safetensors; pickles run code")
    if prefix[8:9] != b"{":
        if _looks_like_old_pickle(prefix) or prefix[:1] in (b"c", b"(") and b"\n" in prefix[:64]:
            raise UnsafeCheckpoint(f"{what} looks like a protocol-0/1 pickle, not safetensors")
        raise MalformedCheckpoint(f"{what} is not a safetensors file")


def parse_safetensors_header(blob: _Blob, max_header_bytes: int = DEFAULT_MAX_HEADER_BYTES
                             ) -> tuple[dict[str, TensorEntry], dict, int]:
    """Validate the header of safetensors BLOB; returns (entries, __metadata__, header length).

    Reads only the first 8 + header bytes. Entries are {dtype, shape, data_offsets}; the
    offsets must tile the data section [0, size - 8 - n) exactly, in any order.
    """
    what = WEIGHTS_NAME
    if blob.size < 10:
        raise MalformedCheckpoint(f"{what} is {blob.size} bytes: too short for safetensors")
    prefix = blob.read(0, 4096)
    _sniff_weights(prefix, blob.size, what)
    length = struct.unpack("<Q", prefix[:8])[0]
    if length > max_header_bytes:
        raise CheckpointTooLarge(f"{what} declares a {length}-byte header, above the limit of {max_header_bytes}")
    if length > blob.size - 8:
        raise MalformedCheckpoint(f"{what} declares a {length}-byte header but holds only {blob.size - 8} bytes "
                                  "after the length")
    raw = blob.read(8, length)
    if len(raw) != length:
        raise MalformedCheckpoint(f"{what} is truncated inside its header")
    header = _strict_json(raw.rstrip(b" "), f"{what} header")  # the writer pads with spaces
    if not isinstance(header, dict):
        raise MalformedCheckpoint(f"{what} header must be a JSON object")
    metadata = header.pop("__metadata__", {})
    if metadata is None:
        metadata = {}
    if (not isinstance(metadata, dict) or len(metadata) > MAX_METADATA_ENTRIES
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in metadata.items())):
        raise MalformedCheckpoint(f"{what} header: __metadata__ must be a flat map of strings "
                                  f"(at most {MAX_METADATA_ENTRIES})")
    entries: dict[str, TensorEntry] = {}
    for name, entry in header.items():
        if name.startswith("__"):
            raise MalformedCheckpoint(f"{what} header: unknown special key {name!r:.80}")
        if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data_offsets"}:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} must hold exactly dtype, shape, "
                                      "data_offsets")
        dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
        if not isinstance(dtype, str) or dtype not in SAFETENSORS_DTYPES:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} has unsupported dtype {dtype!r:.40}; "
                                      f"known {sorted(SAFETENSORS_DTYPES)}")
        if (not isinstance(shape, list) or len(shape) > 8
                or not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < 2**48 for d in shape)):
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} has a bad shape {shape!r:.80}")
        if (not isinstance(offsets, list) or len(offsets) != 2
                or not all(isinstance(o, int) and not isinstance(o, bool) and o >= 0 for o in offsets)):
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} has bad data_offsets {offsets!r:.80}")
        torch_dtype = SAFETENSORS_DTYPES[dtype]
        nbytes = math.prod(shape) * torch_dtype.itemsize
        if offsets[1] - offsets[0] != nbytes:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} spans {offsets[1] - offsets[0]} bytes; "
                                      f"shape {shape} x {dtype} needs {nbytes}")
        entries[name] = TensorEntry(torch_dtype, tuple(shape), offsets[0], offsets[1])
    data_size = blob.size - 8 - length
    position = 0
    for name, entry in sorted(entries.items(), key=lambda item: (item[1].begin, item[1].end)):
        if entry.begin != position:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} starts at {entry.begin}, expected "
                                      f"{position} (tensors must tile the data without gaps or overlaps)")
        position = entry.end
    if position != data_size:
        raise MalformedCheckpoint(f"{what}: tensors cover {position} bytes of a {data_size}-byte data section")
    return entries, metadata, length


def _match_tensors(found: dict[str, tuple[tuple[int, ...], torch.dtype]],
                   expected: dict[str, tuple[tuple[int, ...], torch.dtype]], error=TensorMismatch) -> None:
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


# --- loading ------------------------------------------------------------------------------


def _canonical_tar(members: dict[str, bytes], out) -> None:
    """Write the canonical archive of MEMBERS to OUT: uncompressed ustar, fixed order and metadata."""
    with tarfile.open(fileobj=out, mode="w|", format=tarfile.USTAR_FORMAT) as tf:
        for name in MEMBERS:
            info = tarfile.TarInfo(name)
            info.size = len(members[name])
            info.mode, info.mtime, info.uid, info.gid, info.uname, info.gname = 0o644, 0, 0, 0, "", ""
            tf.addfile(info, io.BytesIO(members[name]))


class _HashWriter:
    def __init__(self) -> None:
        self.hash = hashlib.sha256()

    def write(self, data: bytes) -> int:
        self.hash.update(data)
        return len(data)


def _canonical_sha256(members: dict[str, bytes]) -> str:
    writer = _HashWriter()
    _canonical_tar(members, writer)
    return writer.hash.hexdigest()


def _normalise_sha256(expected: str) -> str:
    if not isinstance(expected, str) or not re.fullmatch(r"[0-9a-fA-F]{64}", expected.strip()):
        raise ValueError(f"expected sha256 must be 64 hex digits; got {expected!r:.80}")
    return expected.strip().lower()


def _check_sha256(actual: str, expected: str | None, where: str) -> None:
    if expected is not None and not hmac.compare_digest(actual, _normalise_sha256(expected)):
        raise ChecksumMismatch(f"{where}: sha256 {actual} does not match the expected {_normalise_sha256(expected)}")


def load_checkpoint(path: str | os.PathLike, max_bytes: int = DEFAULT_MAX_BYTES, *,
                    max_config_bytes: int = DEFAULT_MAX_CONFIG_BYTES,
                    max_header_bytes: int = DEFAULT_MAX_HEADER_BYTES,
                    expected_sha256: str | None = None) -> LoadedCheckpoint:
    """Load the checkpoint folder or archive at PATH into a server-built model, in eval mode.

    Never unpickles. Refuses anything malformed with a CheckpointError subclass (see the
    module docstring for the checks and their order). EXPECTED_SHA256, when given, is checked
    against the same bytes that are loaded.
    """
    blobs, digest = _open_checkpoint(path, max_bytes, max_config_bytes)
    try:
        config, manifest = parse_manifest(blobs[CONFIG_NAME].read_all(), max_config_bytes)
        weights = blobs[WEIGHTS_NAME]
        entries, _, header_length = parse_safetensors_header(weights, max_header_bytes)
        expected = expected_tensors(config)
        model_bytes = sum(math.prod(shape) * dtype.itemsize for shape, dtype in expected.values())
        _limit(model_bytes, max_bytes, f"the model {config.to_dict()['architecture']} this config builds")
        _match_tensors({n: (e.shape, e.dtype) for n, e in entries.items()}, expected)
        header = weights.read(0, 8 + header_length)
        data = weights.read_all()
        if data[:8 + header_length] != header:
            raise MalformedCheckpoint(f"{WEIGHTS_NAME} changed while being read")
        if digest is None:
            digest = _canonical_sha256({CONFIG_NAME: blobs[CONFIG_NAME].read_all(), WEIGHTS_NAME: data})
    finally:
        for blob in blobs.values():
            blob.close()
    _check_sha256(digest, expected_sha256, f"checkpoint {Path(path).name}")

    from safetensors import SafetensorError
    from safetensors.torch import load as load_safetensors

    try:
        tensors = load_safetensors(bytes(data))
    except (SafetensorError, ValueError, RuntimeError) as error:
        raise MalformedCheckpoint(f"{WEIGHTS_NAME}: {error}") from None
    del data
    _match_tensors({n: (tuple(t.shape), t.dtype) for n, t in tensors.items()}, expected)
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


# --- archives and digests -----------------------------------------------------------------


def _read_folder_members(directory: Path, max_bytes: int, max_config_bytes: int) -> dict[str, bytes]:
    blobs = _folder_blobs(directory, max_bytes, max_config_bytes)
    try:
        return {name: blob.read_all() for name, blob in blobs.items()}
    finally:
        for blob in blobs.values():
            blob.close()


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(temp, 0o644)
        os.replace(temp, path)
        _fsync_dir(path.parent)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise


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
    members = _read_folder_members(directory, max_bytes, DEFAULT_MAX_CONFIG_BYTES)
    writer = _HashWriter()

    class _Tee:
        def __init__(self, f) -> None:
            self.f = f

        def write(self, data: bytes) -> int:
            writer.write(data)
            return self.f.write(data)

    _atomic_write(archive_path, lambda f: _canonical_tar(members, _Tee(f)))
    return writer.hash.hexdigest()


def unpack_checkpoint(archive_path: str | os.PathLike, directory: str | os.PathLike, *,
                      expected_sha256: str | None = None, max_bytes: int = DEFAULT_MAX_BYTES) -> Path:
    """Extract checkpoint archive ARCHIVE_PATH into the new folder DIRECTORY (atomically).

    Only config.json and model.safetensors are ever written, from bytes held in memory: the
    archive's paths, links and modes are never used. The same archive checks as
    load_checkpoint apply; EXPECTED_SHA256, when given, is checked first. Returns DIRECTORY.
    """
    archive_path, directory = Path(archive_path), Path(directory)
    members, digest = _read_archive(archive_path, max_bytes, DEFAULT_MAX_CONFIG_BYTES)
    _check_sha256(digest, expected_sha256, f"checkpoint archive {archive_path.name}")
    if directory.exists():
        raise FileExistsError(f"{directory} exists; unpack into a new folder")
    directory.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", suffix=".tmp", dir=directory.parent))
    try:
        for name in MEMBERS:
            _write_file(temp / name, members[name])
        os.chmod(temp, 0o755)
        os.rename(temp, directory)
        _fsync_dir(directory.parent)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        raise
    return directory


def checkpoint_sha256(path: str | os.PathLike, max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """The sha256 of an archive's bytes, or of the canonical archive of a checkpoint folder."""
    path = Path(path)
    if path.is_dir():
        return _canonical_sha256(_read_folder_members(path, max_bytes, DEFAULT_MAX_CONFIG_BYTES))
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(2**20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def verify_sha256(path: str | os.PathLike, expected: str, max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """Raise ChecksumMismatch unless PATH's sha256 (see checkpoint_sha256) is EXPECTED; returns it."""
    expected = _normalise_sha256(expected)
    actual = checkpoint_sha256(path, max_bytes)
    _check_sha256(actual, expected, f"checkpoint {Path(path).name}")
    return actual
