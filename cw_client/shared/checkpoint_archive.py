"""The canonical checkpoint archive, written in one place for the client and the server.

A checkpoint's sha256 is that of its archive; for a folder, that of the archive written
here: an uncompressed ustar of config.json then model.safetensors with fixed metadata
(mode 0644, mtime 0, no owner). The client uploads these bytes and the server digests a
folder through the same function, so both report one sha256 for one checkpoint;
`upload_bytes` is what `cw submit` uploads for a path, and what `cw-server validate` checks.
"""
from __future__ import annotations

import io
import tarfile
from pathlib import Path
from typing import Protocol

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
MEMBERS = (CONFIG_NAME, WEIGHTS_NAME)  # the canonical archive order


class Writable(Protocol):
    def write(self, data: bytes, /) -> object: ...


def write_canonical_tar(members: dict[str, bytes], out: Writable, order: tuple[str, ...] = MEMBERS) -> None:
    """Write the canonical archive of MEMBERS (by default the bytes of config.json and
    model.safetensors; an ONNX checkpoint passes its own member `order`, optional members
    left out) to OUT, which need only `write` (a file, a hash sink): tar's stream mode never
    seeks."""
    stray = set(members) - set(order)
    if stray:
        raise ValueError(f"members {sorted(stray)} have no place in the archive order {order}")
    with tarfile.open(fileobj=out, mode="w|", format=tarfile.USTAR_FORMAT) as tf:  # type: ignore[call-overload]
        for name in (n for n in order if n in members):
            info = tarfile.TarInfo(name)
            info.size = len(members[name])
            info.mode, info.mtime, info.uid, info.gid, info.uname, info.gname = 0o644, 0, 0, 0, "", ""
            tf.addfile(info, io.BytesIO(members[name]))


def canonical_tar(members: dict[str, bytes], order: tuple[str, ...] = MEMBERS) -> bytes:
    """The canonical archive of MEMBERS as bytes."""
    out = io.BytesIO()
    write_canonical_tar(members, out, order)
    return out.getvalue()


def folder_members(path: str | Path) -> dict[str, bytes]:
    """The two files of checkpoint folder PATH (FileNotFoundError naming what is missing).

    This reads without the server's checks (links, sizes, extra files): the server applies
    them to whatever arrives."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"no checkpoint folder at {path}")
    missing = [name for name in MEMBERS if not (path / name).is_file()]
    if missing:
        raise FileNotFoundError(f"checkpoint folder {path} lacks {missing}")
    return {name: (path / name).read_bytes() for name in MEMBERS}


def upload_bytes(path: str | Path) -> bytes:
    """The bytes to upload for PATH: a checkpoint folder as its canonical archive (so the
    sha256 is the one the server's results report), or an existing archive file as it is."""
    path = Path(path)
    if path.is_file():
        return path.read_bytes()
    return canonical_tar(folder_members(path))
