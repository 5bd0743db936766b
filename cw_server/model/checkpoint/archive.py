"""Reading a checkpoint's two files from a folder or a plain tar, refusing every trick.

The container checks, in order: pickle-like names before any read; sizes from the file
system or the tar headers before reading a file; then exactly the two members as regular
files (no absolute paths, '..', links, devices, sparse members, duplicates or others).
Only an uncompressed tar is read: compressed archives and zips are refused by their first
bytes without being opened (PyTorch, TorchScript, torch.export and numpy .npz files are
zips that hold pickles, and one archive format is half the attack surface of two).
"""
from __future__ import annotations

import hashlib
import io
import os
import re
import stat
import tarfile
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from cw_server.model.checkpoint.errors import (
    CheckpointError,
    MalformedCheckpoint,
    UnsafeCheckpoint,
    UnsupportedCheckpoint,
    check_limit,
)
from cw_server.model.checkpoint.format import (
    COMPRESSED_MAGIC,
    CONFIG_NAME,
    MAX_ARCHIVE_MEMBERS,
    MAX_DIRECTORY_ENTRIES,
    MEMBERS,
    NUMPY_MAGIC,
    ZIP_MAGIC,
)
from cw_server.model.checkpoint.sniff import is_pickle, looks_like_old_pickle, sniff_numpy, unsafe_name


def check_member_name(name: str, where: str) -> None:
    """Unsafe paths and pickle names raise UnsafeCheckpoint; other unexpected names Malformed."""
    if not name or "\x00" in name:
        raise UnsafeCheckpoint(f"{where}: empty or NUL in member name {name!r}")
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or PurePosixPath(name).is_absolute():
        raise UnsafeCheckpoint(f"{where}: absolute member path {name!r}")
    if ".." in re.split(r"[/\\]", name):
        raise UnsafeCheckpoint(f"{where}: member path {name!r} climbs out with '..'")
    reason = unsafe_name(name)
    if reason:
        raise UnsafeCheckpoint(f"{where}: {reason}")
    if name not in MEMBERS:
        raise MalformedCheckpoint(f"{where}: unexpected member {name!r}; a checkpoint holds exactly {list(MEMBERS)}")


def _read_exact(f: BinaryIO, size: int, what: str) -> bytes:
    data = f.read(size + 1)
    if len(data) != size:
        raise MalformedCheckpoint(f"{what} changed size while being read")
    return data


class Blob:
    """A checkpoint file: its size, known before reading, and bounded reads."""

    def __init__(self, name: str, size: int, data: bytes | None = None, file: BinaryIO | None = None) -> None:
        self.name, self.size, self._data, self._file = name, size, data, file

    def read(self, start: int, count: int) -> bytes:
        if self._data is not None:
            return self._data[start:start + count]
        assert self._file is not None
        self._file.seek(start)
        return self._file.read(count)

    def read_all(self) -> bytes:
        if self._data is None:
            assert self._file is not None
            self._file.seek(0)
            self._data = _read_exact(self._file, self.size, self.name)
        return self._data

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _open_regular(path: Path, where: str) -> tuple[BinaryIO, int]:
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


def _member_limit(name: str, max_bytes: int, max_config_bytes: int) -> int:
    return max_config_bytes if name == CONFIG_NAME else max_bytes


def folder_blobs(path: Path, max_bytes: int, max_config_bytes: int) -> dict[str, Blob]:
    """The two files of checkpoint folder PATH, opened (not read) after the name and size checks."""
    where = f"checkpoint folder {path}"
    names = []
    with os.scandir(path) as entries:
        for entry in entries:
            names.append(entry.name)
            if len(names) > MAX_DIRECTORY_ENTRIES:
                raise MalformedCheckpoint(f"{where} holds more than {MAX_DIRECTORY_ENTRIES} entries")
    for name in sorted(names, key=lambda n: (unsafe_name(n) is None, n)):  # pickle names reported first
        check_member_name(name, where)
        if os.path.islink(path / name):
            raise UnsafeCheckpoint(f"{where}: {name} is a symbolic link")
    missing = [n for n in MEMBERS if n not in names]
    if missing:
        raise MalformedCheckpoint(f"{where} lacks {missing}; a checkpoint holds exactly {list(MEMBERS)}")
    blobs: dict[str, Blob] = {}
    try:
        for name in MEMBERS:
            f, size = _open_regular(path / name, where)
            blobs[name] = Blob(name, size, file=f)
            check_limit(size, _member_limit(name, max_bytes, max_config_bytes), f"{where}: {name}")
    except BaseException:
        for blob in blobs.values():
            blob.close()
        raise
    return blobs


def read_folder_members(directory: Path, max_bytes: int, max_config_bytes: int) -> dict[str, bytes]:
    """The bytes of checkpoint folder DIRECTORY's two files (same checks as folder_blobs)."""
    blobs = folder_blobs(directory, max_bytes, max_config_bytes)
    try:
        return {name: blob.read_all() for name, blob in blobs.items()}
    finally:
        for blob in blobs.values():
            blob.close()


def strict_tar_members(data: bytes, where: str, *, limit_of: Callable[[str], int],
                       check_name: Callable[[str, str], None], max_members: int) -> dict[str, bytes]:
    """The regular-file members of an uncompressed tar, each refused before it is read when
    it is a link, device, fifo or sparse file, has a name `check_name(name, where)` refuses,
    is a duplicate, or is larger than `limit_of(name)`; more than `max_members` members,
    a truncated member or data after the archive's end are refused too. The one reader of
    submitted archives: reference checkpoints and ONNX checkpoints alike."""
    members: dict[str, bytes] = {}
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as tf:
            count = 0
            while (info := tf.next()) is not None:
                count += 1
                if count > max_members:
                    raise MalformedCheckpoint(f"{where} holds more than {max_members} members")
                name = info.name
                if info.issym() or info.islnk():
                    raise UnsafeCheckpoint(f"{where}: member {name!r:.80} is a link")
                if info.ischr() or info.isblk() or info.isfifo() or info.isdev() or info.issparse():
                    raise UnsafeCheckpoint(f"{where}: member {name!r:.80} is a device, fifo or sparse file")
                check_name(name.rstrip("/") if info.isdir() else name, where)
                if info.isdir() or not info.isreg():
                    raise MalformedCheckpoint(f"{where}: member {name!r} is not a regular file")
                if name in members:
                    raise UnsafeCheckpoint(f"{where}: duplicate member {name!r}")
                check_limit(info.size, limit_of(name), f"{where}: {name}")
                member = tf.extractfile(info)
                content = member.read(info.size + 1) if member is not None else b""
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


def read_archive(path: Path, max_bytes: int, max_config_bytes: int) -> tuple[dict[str, bytes], str]:
    """The two members of archive PATH, and the sha256 of its bytes."""
    where = f"checkpoint archive {path.name}"
    reason = unsafe_name(path.name)
    if reason:
        raise UnsafeCheckpoint(f"{where}: {reason}; checkpoints are safetensors + config.json")
    f, size = _open_regular(path, where)
    with f:
        check_limit(size, max_bytes, where)
        data = _read_exact(f, size, where)
    digest = hashlib.sha256(data).hexdigest()
    for magic, kind in COMPRESSED_MAGIC.items():
        if data.startswith(magic):
            raise UnsupportedCheckpoint(f"{where} is {kind}-compressed; archives must be an uncompressed tar")
    if is_pickle(data):
        raise UnsafeCheckpoint(f"{where} is a pickle (protocol {data[1]}); pickles run code when loaded")
    if data.startswith(NUMPY_MAGIC):
        raise sniff_numpy(data, where)
    if data.startswith(ZIP_MAGIC):
        raise UnsafeCheckpoint(f"{where} is a zip archive, not opened: PyTorch, TorchScript, torch.export and "
                               "numpy .npz files are zips that hold pickles; a checkpoint is a plain tar "
                               "(pack_checkpoint) or a folder")
    if data[257:262] == b"ustar":
        members = strict_tar_members(data, where, check_name=check_member_name, max_members=MAX_ARCHIVE_MEMBERS,
                                     limit_of=lambda name: _member_limit(name, max_bytes, max_config_bytes))
    elif looks_like_old_pickle(data):
        raise UnsafeCheckpoint(f"{where} looks like a protocol-0/1 pickle; pickles run code when loaded")
    elif len(data) > 8 and data[8:9] == b"{":
        raise UnsupportedCheckpoint(f"{where} is a bare safetensors file; a checkpoint also needs config.json "
                                    "(save_checkpoint + pack_checkpoint)")
    else:
        raise UnsupportedCheckpoint(f"{where} is neither a checkpoint folder nor an uncompressed tar archive")
    missing = [n for n in MEMBERS if n not in members]
    if missing:
        raise MalformedCheckpoint(f"{where} lacks {missing}; a checkpoint holds exactly {list(MEMBERS)}")
    return members, digest


def open_checkpoint(path: str | os.PathLike, max_bytes: int,
                    max_config_bytes: int) -> tuple[dict[str, Blob], str | None]:
    """The two files of the checkpoint at PATH, and the archive's sha256 (None for a folder)."""
    path = Path(path)
    if path.is_dir():
        return folder_blobs(path, max_bytes, max_config_bytes), None
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    members, digest = read_archive(path, max_bytes, max_config_bytes)
    return {name: Blob(name, len(data), data=data) for name, data in members.items()}, digest
