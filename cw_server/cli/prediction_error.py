"""`cw-server prediction-error` (formerly `rollout-eval`): latent prediction error versus
rollout horizon on held-out data.

For each window of a dataset's episodes the first frame is encoded and rolled out with
the recorded, zero and uniform random actions; the table is the mean squared error against
the encoded later frames at k = 1..horizon (the paper's figure "robustness" (a)).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cw_client.shared.arguments import add_checkpoint
from cw_server.data.dataset import load_dataset


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint(parser, "reference checkpoint folder or archive")
    parser.add_argument("--data", type=Path, required=True,
                        help="a held-out dataset (cw-server collect --split heldout)")
    parser.add_argument("--episodes", type=int, default=10, help="the first N episodes")
    parser.add_argument("--horizon", type=int, default=6)
    parser.add_argument("--stride", type=int, default=4, help="a window starts every STRIDE frames")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actions")
    parser.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    from cw_server.model.checkpoint import CheckpointError, load_checkpoint  # torch: only when run
    from cw_server.planning.prediction_error import ACTION_KINDS, latent_prediction_error

    try:
        model = load_checkpoint(args.checkpoint).model
        dataset = load_dataset(args.data)
    except (CheckpointError, OSError, ValueError) as error:
        print(f"cw-server prediction-error: {error}", file=sys.stderr)
        return 2
    keys = model.config.modalities + ("action",)
    episodes = [dataset.episode(i, keys) for i in range(min(args.episodes, len(dataset)))]
    errors = latent_prediction_error(model, episodes, args.horizon, stride=args.stride, seed=args.seed)
    if args.json:
        print(json.dumps(errors.to_dict(), indent=2))
        return 0
    print(f"latent prediction MSE over {errors.windows} windows of {len(episodes)} episodes")
    print("k  " + "".join(f"{kind:>12}" for kind in ACTION_KINDS))
    for k in range(errors.horizon):
        print(f"{k + 1:<3}" + "".join(f"{errors.mse[kind][k]:>12.4f}" for kind in ACTION_KINDS))
    return 0
