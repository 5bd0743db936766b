"""`cw-server train` (also the program `cw-train`): train the reference world model on a
`cw-server collect` dataset.

    cw-server train --data usb.zarr --modalities pointcloud,tactile_force_field_right --out runs/usb

Re-running the same command resumes from the run's last checkpoint.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cw_client.shared.arguments import int_list
from cw_client.shared.modalities import MODALITY_SPECS, validate_modalities
from cw_server.model.config import (
    FUSIONS,
    PLAN_COSTS,
    REGULARISED,
    REGULARISERS,
    VISUAL_MODALITIES,
    ConfigError,
    ModelConfig,
)


def model_config(modalities: tuple[str, ...], action_dim: int, **overrides) -> ModelConfig:
    """A ModelConfig from observation keys: one visual key, optionally one tactile kind."""
    visual = [m for m in modalities if m in VISUAL_MODALITIES]
    tactile = [m for m in modalities if m not in VISUAL_MODALITIES]
    if len(visual) != 1:
        raise ConfigError(f"name exactly one visual modality of {VISUAL_MODALITIES}; got {list(modalities)}")
    specs = [MODALITY_SPECS[m] for m in tactile]
    kinds = {spec.kind for spec in specs if spec.tactile}
    if len(kinds) > 1 or not all(spec.tactile for spec in specs):
        raise ConfigError(f"name at most one tactile kind (depth, rgb or force_field); got {tactile}")
    fingers = tuple(spec.finger for spec in specs if spec.finger is not None)
    return ModelConfig(visual=visual[0], tactile=kinds.pop() if kinds else "none", action_dim=action_dim,
                       **({"fingers": fingers} if fingers else {}), **overrides)


HELP = "train the reference world model on a `cw-server collect` dataset (resumable)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `cw-server train` and `cw-train` (one parser setup for both)."""
    parser.set_defaults(program=parser.prog)  # errors name the program that was run
    parser.add_argument("--data", type=Path, required=True, help="zarr dataset from `cw-server collect`")
    parser.add_argument("--modalities", required=True, help="e.g. pointcloud,tactile_force_field_right")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, metrics.csv)")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--weight-decay", type=float, default=1e-4)
    parser.add_argument("--horizon", type=int, default=2, help="autoregressive training horizon")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--val-fraction", type=float, default=0.1, help="fraction of episodes held out")
    parser.add_argument("--log-every", type=int, default=100)
    parser.add_argument("--checkpoint-every", type=int, default=1000)
    model = parser.add_argument_group("model (defaults: the paper's)")
    model.add_argument("--latent-dim", type=int, default=512)
    model.add_argument("--taxel-dim", type=int, default=64)
    model.add_argument("--fusion", choices=FUSIONS, default="concat")
    model.add_argument("--dim-match", action="store_true")
    model.add_argument("--regulariser", choices=REGULARISERS, default="vc")
    model.add_argument("--regularise", choices=REGULARISED, default="visual")
    model.add_argument("--plan-cost", choices=PLAN_COSTS, default="fused")
    model.add_argument("--cnn-widths", type=int_list, default=(16, 32, 32), help="comma-separated")
    model.add_argument("--pointnet-widths", type=int_list, default=(64, 128, 256, 512), help="comma-separated")
    model.add_argument("--image-size", type=int, default=256)
    model.add_argument("--action-range", choices=("demonstrations", "full"), default="demonstrations",
                       help="where CEM samples this model's actions: within the largest |action| per dimension of "
                            "the dataset's demonstrations (cw_server.model.action_range), or the whole [-1, 1]")


def run(args: argparse.Namespace) -> int:
    """Train as ARGS say (torch is imported here, not when the command line is built)."""
    import torch

    from cw_server.data.dataset import DatasetError, load_dataset
    from cw_server.model.action_range import demonstration_action_range
    from cw_server.model.training import TrainConfig, latest_checkpoint, train

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        modalities = validate_modalities(tuple(m.strip() for m in args.modalities.split(",") if m.strip()))
        dataset = load_dataset(args.data)
        action_dim = int(dataset.data["action"].shape[1])
        action_range = (demonstration_action_range(dataset.data["action"][:dataset.num_frames])
                        if args.action_range == "demonstrations" else None)
        model = model_config(modalities, action_dim, action_range=action_range,
                             latent_dim=args.latent_dim, taxel_dim=args.taxel_dim,
                             fusion=args.fusion, dim_match=args.dim_match, regulariser=args.regulariser,
                             regularise=args.regularise, plan_cost=args.plan_cost, cnn_widths=tuple(args.cnn_widths),
                             pointnet_widths=tuple(args.pointnet_widths), image_size=args.image_size)
        config = TrainConfig(data=args.data, out=args.out, model=model, steps=args.steps, batch=args.batch, lr=args.lr,
                             weight_decay=args.weight_decay, horizon=args.horizon, seed=args.seed, device=args.device,
                             val_fraction=args.val_fraction, log_every=args.log_every,
                             checkpoint_every=args.checkpoint_every)
        trained = train(config)
    except (DatasetError, ValueError, OSError) as error:  # a missing or malformed dataset: one line
        print(f"{args.program}: {error}", file=sys.stderr)
        return 2
    print(f"trained to step {trained.step}; checkpoint {latest_checkpoint(args.out)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`cw-train`, the former program name: `cw-server train` with the same options."""
    parser = argparse.ArgumentParser(prog="cw-train", description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
