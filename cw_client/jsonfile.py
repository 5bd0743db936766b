"""Atomic JSON files: results are written so that a kill never leaves half a file.

The data goes to a temporary file beside the target, is flushed and fsynced, then renamed
over it, so a reader sees the old file or the new one. numpy values are written as plain
numbers and lists. Used by every writer of summaries, job records and progress, on both
sides of the wire.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def write_json(path: str | os.PathLike, data: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "w") as f:
            f.write(json.dumps(data, indent=2, default=_jsonable) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
