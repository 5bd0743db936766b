"""Atomic JSON files: results are written so that a kill never leaves half a file.

numpy values are written as plain numbers and lists. Used by every writer of summaries,
job records and progress, on both sides of the wire.
"""
from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from cw_client.shared.atomic import atomic_write


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Replace PATH with DATA as indented JSON, atomically (`cw_client.shared.atomic`)."""
    atomic_write(path, (json.dumps(data, indent=2, default=_jsonable) + "\n").encode())
