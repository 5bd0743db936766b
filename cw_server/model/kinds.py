"""The one place a submitted checkpoint's kind is decided: its config.json `format` field.

`contactworld-onnx/1` archives go to the ONNX loader (cw_server.model.onnx); everything else
goes to the reference loader (cw_server.model.checkpoint), which also reports every
malformed or unknown input. Both return an object with `model` (a planning model whose
`config.modalities` the environments are made with), `task`, `sha256` and `metadata`.
"""
from __future__ import annotations

import os

from cw_server.model.checkpoint import load_checkpoint
from cw_server.model.onnx.format import FORMAT as ONNX_FORMAT
from cw_server.model.onnx.format import peek_format


def load_world_model(path: str | os.PathLike, *, threads: int = 1, validate_only: bool = False,
                     expected_sha256: str | None = None):
    """The checkpoint at PATH loaded by the loader its format names (see the module docstring).

    THREADS sizes the ONNX sessions (the reference model follows torch's setting);
    VALIDATE_ONLY is the submission validator's mode: ONNX graphs also get a trial run;
    EXPECTED_SHA256 refuses an archive whose bytes are not the ones validated."""
    if peek_format(path) == ONNX_FORMAT:
        from cw_server.model.onnx.runtime import SessionLimits, load_onnx_checkpoint

        return load_onnx_checkpoint(path, session=SessionLimits(threads=threads), probe=validate_only,
                                   expected_sha256=expected_sha256)
    return load_checkpoint(path, expected_sha256=expected_sha256)

