"""A checkpoint shipped to a worker as archive bytes (`Work.archive`), loaded there.

A worker never opens a user's path: the server validated the archive once and ships its
bytes; the worker writes them to a private temporary file and loads them with the full
checks of their kind, refusing bytes whose sha256 is not the validated one.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from cw_server.model.kinds import load_world_model


def load_shipped(archive: bytes, sha256: str, *, threads: int = 1):
    """A checkpoint shipped as archive bytes (Work.archive): written to a private
    temporary file and loaded by its kind with the full checks, refused unless its sha256 is
    `sha256`; THREADS sizes an ONNX model's sessions."""
    with tempfile.TemporaryDirectory(prefix="cw-shipped-") as tmp:
        path = Path(tmp) / "checkpoint.tar"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(archive)
        return load_world_model(path, threads=threads, expected_sha256=sha256)
