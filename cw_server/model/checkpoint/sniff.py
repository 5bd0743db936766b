"""Recognising pickles, code and numpy files by their names and first bytes, before parsing.

A submitted file is judged by what it is, not by what it claims: these checks run before
any parser that could be fooled, so a pickle is refused as unsafe whatever it is called.
"""
from __future__ import annotations

import io
import os
import re

from cw_server.model.checkpoint.errors import (
    CheckpointError,
    MalformedCheckpoint,
    UnsafeCheckpoint,
    UnsupportedCheckpoint,
)
from cw_server.model.checkpoint.format import PICKLE_OPCODES_0, TORCH_MARKERS, UNSAFE_SUFFIXES


def unsafe_name(name: str) -> str | None:
    """Why NAME (a file or member name) marks a pickle or code, else None."""
    parts = [p for p in re.split(r"[/\\]", name) if p]
    lowered = [p.lower() for p in parts]
    for part in lowered:
        if part.endswith(UNSAFE_SUFFIXES):
            return f"{name!r} names a pickle or program file ({os.path.splitext(part)[1]})"
        if part in TORCH_MARKERS:
            return f"{name!r} marks a PyTorch / TorchScript / torch.export archive, which hold pickles"
    return None


def is_pickle(data: bytes) -> bool:
    """A protocol 2-5 pickle: the PROTO opcode and a known version."""
    return data[:1] == b"\x80" and data[1:2] in (b"\x01", b"\x02", b"\x03", b"\x04", b"\x05")


def looks_like_old_pickle(data: bytes) -> bool:
    """Protocol 0/1 pickles: a known first opcode and the STOP opcode '.' last."""
    return len(data) >= 2 and data[:1] in [bytes([b]) for b in PICKLE_OPCODES_0] and data.rstrip(b"\n")[-1:] == b"."


def sniff_numpy(data: bytes, what: str) -> CheckpointError:
    """The refusal for a numpy file: unsafe when its dtype holds objects (pickles)."""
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
