"""`cw-server validate CHECKPOINT [--task T] [--rollout-precision P]`: would a server take it?

Runs, locally and without a server, the checks `submit` applies, with the server's own code:
the upload size limit of a server with the default configuration, the submission
validator's checks of the archive (`check_checkpoint`: names, sizes, container, manifest,
tensors or ONNX graphs with their trial run) and, with --task, `submit`'s last checks
(`check_fit`: the task the model was trained for, the rollout precision). A folder is
checked as the canonical archive `cw submit` would upload for it, so the sha256 printed is
the one the server will report. Prints the facts and one verdict line; exit status 0 when
the checkpoint would be accepted, 1 when it would be refused (and why).
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from cw_client.shared.arguments import add_checkpoint
from cw_server.planning.precision import ROLLOUT_PRECISIONS
from cw_server.tasks.registry import TASKS

EXIT_REFUSED = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint(parser, "checkpoint folder or archive (the reference format or contactworld-onnx/1)")
    parser.add_argument("--task", choices=sorted(TASKS), default=None, metavar="TASK",
                        help="the task you will submit it for (default: the one the checkpoint names)")
    parser.add_argument("--rollout-precision", choices=ROLLOUT_PRECISIONS, default="float32",
                        help="the rollout precision you will submit with (default float32, as `cw submit`)")


def _mib(size: int) -> str:
    return f"{size / 2**20:.1f} MiB"


def run(args: argparse.Namespace) -> int:
    from cw_client.shared.checkpoint_archive import upload_bytes
    from cw_client.shared.errors import InvalidArgument
    from cw_server.service.config import ServerConfig
    from cw_server.service.workers import check_checkpoint, check_fit

    def refused(reason: str) -> int:
        print(f"refused: {reason}")
        return EXIT_REFUSED

    try:
        data = upload_bytes(args.checkpoint)  # what `cw submit` uploads for this path
    except OSError as error:
        return refused(str(error))
    limit = ServerConfig().max_upload_bytes
    print(f"{'archive':<19} {args.checkpoint} ({_mib(len(data))}; a default server takes at most {_mib(limit)})")
    if len(data) > limit:
        return refused(f"the upload of {len(data)} bytes exceeds the default server's {limit}-byte limit "
                       "(max_upload_bytes; `hello` reports a server's own)")
    with tempfile.TemporaryDirectory(prefix="cw-validate-") as scratch:
        archive = Path(scratch) / "checkpoint.tar"
        archive.write_bytes(data)
        try:
            checked = check_checkpoint(str(archive))
        except InvalidArgument as error:
            return refused(error.message)
    print(f"{'sha256':<19} {checked['checkpoint_sha256']}")
    print(f"{'task':<19} {checked['task'] or '(any: the checkpoint names none)'}")
    print(f"{'modalities':<19} {', '.join(checked['modalities'])}")
    print(f"{'rollout precisions':<19} {', '.join(checked['rollout_precisions'])}")
    try:
        check_fit(checked, args.task, args.rollout_precision)
    except InvalidArgument as error:
        return refused(error.message)
    task = args.task or checked["task"]
    for_what = f"for {task}" if task is not None else "for any task (it names none)"
    print(f"valid: a server with the default configuration accepts it {for_what} at {args.rollout_precision}")
    return 0
