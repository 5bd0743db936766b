"""`cw-server export-onnx`: write a reference checkpoint as a `contactworld-onnx/1` archive."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cw_client.shared.arguments import add_checkpoint


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint(parser, "reference checkpoint folder or archive")
    parser.add_argument("--out", type=Path, required=True, help="the ONNX checkpoint archive to write (.tar)")


def run(args: argparse.Namespace) -> int:
    """Exit 2, with the reason, for a checkpoint that cannot be written as ONNX: e.g. an
    image model at an image size other than its camera's, whose antialiased bilinear
    resize has no form in the ONNX opset the archive format pins (torch's
    UnsupportedOperatorError), rather than a traceback."""
    from torch.onnx.errors import UnsupportedOperatorError  # torch and onnx: only when exporting

    from cw_server.model.checkpoint import CheckpointError
    from cw_server.model.onnx.export import export_onnx

    try:
        digest = export_onnx(args.checkpoint, args.out)
    except (CheckpointError, FileNotFoundError) as error:
        print(f"cw-server export-onnx: {error}", file=sys.stderr)
        return 2
    except UnsupportedOperatorError as error:
        print(f"cw-server export-onnx: this model has no ONNX form yet: {error}", file=sys.stderr)
        return 2
    print(f"{args.out}: contactworld-onnx/1, sha256 {digest}")
    return 0
