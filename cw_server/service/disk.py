"""The server's disk: what a failed write means to a client, and logs that rotate whole lines.

Anything a request writes (upload parts, job records, the results store, the audit log)
can meet a full disk (ENOSPC, EDQUOT) or a failing one (EIO). Neither is the client's
fault nor a server bug, and both may pass: `disk_error` turns them into the typed,
retryable errors the request is answered with (RESOURCE_EXHAUSTED, UNAVAILABLE), and
anything else stays an error for the caller to treat as a bug. The audit log and the
server log are `RotatingFile`s: each record is appended whole or not at all
(`cw_client.shared.atomic.append_whole`), and the file is rotated before it would outgrow its
configured size, so no client can fill the disk through them.
"""
from __future__ import annotations

import errno
import os
import sqlite3
from pathlib import Path

from cw_client.shared.atomic import append_whole
from cw_client.shared.errors import ProtocolError, ResourceExhausted, Unavailable

FULL = frozenset((errno.ENOSPC, errno.EDQUOT, errno.EFBIG))
FAILING = frozenset((errno.EIO, errno.EROFS))
SQLITE_IOERR, SQLITE_FULL = 10, 13  # primary result codes (sqlite3.Error.sqlite_errorcode & 0xFF)


def disk_error(error: BaseException, what: str) -> ProtocolError | None:
    """The typed error for a write of WHAT that failed because the disk is full or failing
    (an OSError, or sqlite3's "database or disk is full" and "disk I/O error"); None for any
    other error, which is not the disk's."""
    if isinstance(error, OSError):
        full, failing = error.errno in FULL, error.errno in FAILING
        cause = os.strerror(error.errno) if error.errno else str(error)
    elif isinstance(error, sqlite3.Error):
        code = (getattr(error, "sqlite_errorcode", 0) or 0) & 0xFF
        full, failing, cause = code == SQLITE_FULL, code == SQLITE_IOERR, str(error)
    else:
        return None
    if full:
        return ResourceExhausted(f"the server's disk is full: {what} could not be written ({cause}); nothing "
                                 "was kept, retry later")
    if failing:
        return Unavailable(f"the server's disk failed writing {what} ({cause}); nothing was kept, retry later")
    return None


def free_bytes(path: Path) -> int:
    """Bytes an unprivileged writer may still use on the file system holding PATH."""
    found = os.statvfs(path)
    return found.f_bavail * found.f_frsize


class RotatingFile:
    """An append-only file of whole records at `path`: before a record would take it past
    `max_bytes`, it becomes PATH.1 (PATH.1 becomes PATH.2, ..., `backups` are kept) and a
    new PATH is begun. Written by this process alone."""

    def __init__(self, path: Path, *, max_bytes: int, backups: int) -> None:
        if backups < 1:
            raise ValueError("a rotating file keeps at least one backup")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.max_bytes, self.backups = path, max_bytes, backups
        self.fd = self._open()
        self.size = os.fstat(self.fd).st_size

    def _open(self) -> int:
        return os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def backup(self, number: int) -> Path:
        return self.path.with_name(f"{self.path.name}.{number}")

    def append(self, record: bytes) -> None:
        """RECORD appended whole, or an OSError with the file as it was."""
        if self.size and self.size + len(record) > self.max_bytes:
            self._rotate()
        append_whole(self.fd, record)
        self.size += len(record)

    def _rotate(self) -> None:
        for number in range(self.backups - 1, 0, -1):
            if self.backup(number).exists():
                os.replace(self.backup(number), self.backup(number + 1))
        os.replace(self.path, self.backup(1))  # the open descriptor now writes PATH.1
        try:
            fd = self._open()
        except OSError:
            os.replace(self.backup(1), self.path)  # no new file: go on with the old one
            raise
        os.close(self.fd)
        self.fd, self.size = fd, 0

    def close(self) -> None:
        os.close(self.fd)
