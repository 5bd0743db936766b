"""Atomic files: a kill or a power cut never leaves half a file where a whole one was.

The data goes to a temporary file beside the target, is flushed and fsynced, renamed over
the target, and the folder is fsynced so that the rename itself survives a crash; a reader
sees the old file or the new one. The one definition for both sides of the wire (JSON
summaries, job records, dataset manifests, checkpoint archives, training state).
"""
from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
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


def atomic_write(path: str | os.PathLike, content: bytes | Callable[[BinaryIO], object], *,
                 mode: int = 0o644) -> None:
    """Replace PATH with CONTENT (bytes, or a function that writes to the open binary file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            if isinstance(content, bytes | bytearray | memoryview):
                f.write(content)
            else:
                content(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(temporary, mode)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)
