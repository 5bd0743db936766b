"""Atomic files: a kill or a power cut never leaves half a file where a whole one was.

The data goes to a temporary file beside the target, is flushed and fsynced, renamed over
the target, and the folder is fsynced so that the rename itself survives a crash; a reader
sees the old file or the new one. The one definition for both sides of the wire (JSON
summaries, job records, dataset manifests, checkpoint archives, training state, rollout
videos).

Files that grow (upload parts, episode rows, the audit and server logs) are appended to
whole or not at all (`append_whole`): a write that a full or failing disk cuts short is
cut back off, so such a file never ends in half a record that the next one glues onto.
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import BinaryIO


def fsync_directory(path: str | os.PathLike) -> None:
    """Make the entries of folder PATH (a rename, a new file) durable; a no-op where folders
    cannot be opened (some platforms and file systems)."""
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


@contextmanager
def _replacing(path: Path, suffix: str, mode: int) -> Iterator[Path]:
    """A new empty file beside PATH (named with SUFFIX), readable by its owner only, that
    replaces PATH with MODE, fsynced, once the block ends without an error; on an error it
    is removed and PATH left as it was."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    temporary = Path(name)
    try:
        yield temporary
        fd = os.open(temporary, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(temporary, mode)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)


def append_whole(fd: int, data: bytes | bytearray | memoryview) -> None:
    """Append DATA to the open file FD, all of it or none of it: when a write fails (ENOSPC,
    EIO, ...), the file is cut back to its length before and the OSError raised. Only for a
    file this process alone appends to (its length is read, then written after)."""
    start = os.lseek(fd, 0, os.SEEK_END)
    view = memoryview(data)
    try:
        while view:
            view = view[os.write(fd, view):]
    except OSError:
        try:
            os.ftruncate(fd, start)  # cutting frees blocks: it works on a full disk
        except OSError:
            pass
        raise


def append_to(path: str | os.PathLike, data: bytes | bytearray | memoryview, *, fsync: bool = False) -> None:
    """`append_whole` to the file at PATH (created when missing), fsynced when FSYNC."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        append_whole(fd, data)
        if fsync:
            os.fsync(fd)
    finally:
        os.close(fd)


def atomic_path(path: str | os.PathLike, *, mode: int = 0o644) -> AbstractContextManager[Path]:
    """`with atomic_path(PATH) as temporary:` a file name for a writer that wants one rather
    than an open file (an encoder choosing its container by the name's suffix, which is
    kept), replacing PATH when the block ends without an error. Written readable by its
    owner only and given MODE at the rename, so a private file is never readable to others,
    even half-written."""
    path = Path(path)
    return _replacing(path, f".tmp{path.suffix}", mode)


def atomic_write(path: str | os.PathLike, content: bytes | Callable[[BinaryIO], object], *,
                 mode: int = 0o644) -> None:
    """Replace PATH with CONTENT (bytes, or a function that writes to the open binary file)."""
    with _replacing(Path(path), ".tmp", mode) as temporary, open(temporary, "wb") as f:
        if isinstance(content, bytes | bytearray | memoryview):
            f.write(content)
        else:
            content(f)
