"""The sha256 that names a checkpoint: of its archive's bytes, or of a folder's canonical archive.

A folder and the archive `pack_checkpoint` writes from it have the same digest, because
the folder's digest is computed over the canonical archive's bytes (written by
`cw_client.shared.checkpoint_archive`, the client's uploader's writer too) without storing them.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import re
from pathlib import Path

from cw_client.shared.checkpoint_archive import write_canonical_tar
from cw_server.model.checkpoint.archive import read_folder_members
from cw_server.model.checkpoint.errors import ChecksumMismatch
from cw_server.model.checkpoint.format import DEFAULT_MAX_BYTES, DEFAULT_MAX_CONFIG_BYTES


class HashWriter:
    """A file-like sink that only hashes what is written to it."""

    def __init__(self) -> None:
        self.hash = hashlib.sha256()

    def write(self, data: bytes) -> int:
        self.hash.update(data)
        return len(data)


def canonical_sha256(members: dict[str, bytes]) -> str:
    """The sha256 of the canonical archive of MEMBERS, computed without writing it."""
    writer = HashWriter()
    write_canonical_tar(members, writer)
    return writer.hash.hexdigest()


def normalise_sha256(expected: str) -> str:
    """EXPECTED as 64 lower-case hex digits; ValueError for anything else."""
    if not isinstance(expected, str) or not re.fullmatch(r"[0-9a-fA-F]{64}", expected.strip()):
        raise ValueError(f"expected sha256 must be 64 hex digits; got {expected!r:.80}")
    return expected.strip().lower()


def check_sha256(actual: str, expected: str | None, where: str) -> None:
    """Raise ChecksumMismatch unless EXPECTED is None or ACTUAL (compared in constant time)."""
    if expected is not None and not hmac.compare_digest(actual, normalise_sha256(expected)):
        raise ChecksumMismatch(f"{where}: sha256 {actual} does not match the expected {normalise_sha256(expected)}")


def checkpoint_sha256(path: str | os.PathLike, max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """The sha256 of an archive's bytes, or of the canonical archive of a checkpoint folder."""
    path = Path(path)
    if path.is_dir():
        return canonical_sha256(read_folder_members(path, max_bytes, DEFAULT_MAX_CONFIG_BYTES))
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(2**20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def verify_sha256(path: str | os.PathLike, expected: str, max_bytes: int = DEFAULT_MAX_BYTES) -> str:
    """Raise ChecksumMismatch unless PATH's sha256 (see checkpoint_sha256) is EXPECTED; returns it."""
    expected = normalise_sha256(expected)
    actual = checkpoint_sha256(path, max_bytes)
    check_sha256(actual, expected, f"checkpoint {Path(path).name}")
    return actual
