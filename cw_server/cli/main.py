"""`cw-server`: the server-side command line, one subcommand per module."""
from __future__ import annotations

import sys

from cw_client import __version__
from cw_client.shared.dispatch import Command, build_parser, run
from cw_server.cli import (
    batch,
    collect,
    demo,
    doctor,
    evaluate,
    export_dataset,
    export_onnx,
    keys,
    leaderboard,
    pairs,
    prediction_error,
    render,
    serve,
    tasks,
    train,
    validate,
)
from cw_server.paths import MissingAssetError

COMMANDS = {
    "demo": Command("start a server, score the reference checkpoint through the client, stop", demo.add_arguments,
                    demo.run),
    "serve": Command("run the evaluation server (ZeroMQ, protocol v1)", serve.add_arguments, serve.run),
    "keys": Command("make CURVE key pairs for the server and its users", keys.add_arguments, keys.run),
    "doctor": Command("find damaged state in a state dir, move it aside, rebuild what can be rebuilt",
                      doctor.add_arguments, doctor.run),
    "render": Command("write a PNG per observation and a contact sheet", render.add_arguments, render.run),
    "tasks": Command("list the tasks with their benchmark pairs", tasks.add_arguments, tasks.run),
    "pairs": Command("rebuild or check the held-out initial-goal pairs", pairs.add_arguments, pairs.run),
    "evaluate": Command("score a world-model checkpoint on held-out pairs", evaluate.add_arguments, evaluate.run),
    "validate": Command("check a checkpoint locally with the server's own submission checks (exit 0: accepted)",
                        validate.add_arguments, validate.run),
    "batch": Command("score many checkpoints and baselines into the results store (resumable)",
                     batch.add_arguments, batch.run),
    "export-onnx": Command("write a reference checkpoint as an ONNX checkpoint (contactworld-onnx/1)",
                           export_onnx.add_arguments, export_onnx.run),
    "prediction-error": Command("latent prediction error vs rollout horizon with true, zero and random actions",
                                prediction_error.add_arguments, prediction_error.run, aliases=("rollout-eval",)),
    "collect": Command("record expert demonstrations into a resumable zarr dataset",
                       collect.add_arguments, collect.run),
    "export-paper": Command(export_dataset.PAPER_HELP, export_dataset.add_paper_arguments, export_dataset.run_paper),
    "export-lerobot": Command(export_dataset.LEROBOT_HELP, export_dataset.add_lerobot_arguments,
                              export_dataset.run_lerobot),
    "train": Command(train.HELP, train.add_arguments, train.run),
    "leaderboard": Command("write the leaderboard's tables, plots, videos and HTML site from finished jobs",
                           leaderboard.add_arguments, leaderboard.run),
    "video": Command("re-render one episode of a finished job as a video", leaderboard.add_video_arguments,
                     leaderboard.run_video),
}


def main(argv: list[str] | None = None) -> int:
    try:
        return run(build_parser("cw-server", "ContactWorld-PyBullet server tools", __version__, COMMANDS), argv)
    except MissingAssetError as error:  # a broken install: one clear line, not a traceback
        print(f"cw-server: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
