"""`cw-train`: train the reference world model on a `cw-server collect` dataset.

    cw-train --data usb.zarr --modalities pointcloud,tactile_force_field_right --out runs/usb

Re-running the same command resumes from the run's last checkpoint.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from cw_client.modalities import MODALITY_SPECS, validate_modalities
from cw_server.data.dataset import load_dataset
from cw_server.model.config import (
    FUSIONS,
    PLAN_COSTS,
    REGULARISED,
    REGULARISERS,
    VISUAL_MODALITIES,
    ConfigError,
    ModelConfig,
)
from cw_server.model.training import TrainConfig, latest_checkpoint, train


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


def _widths(text: str) -> tuple[int, ...]:
    return tuple(int(w) for w in text.split(","))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cw-train", description=__doc__.splitlines()[0])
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
    model.add_argument("--cnn-widths", type=_widths, default=(16, 32, 32))
    model.add_argument("--pointnet-widths", type=_widths, default=(64, 128, 256, 512))
    model.add_argument("--image-size", type=int, default=256)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        modalities = validate_modalities(tuple(m.strip() for m in args.modalities.split(",") if m.strip()))
        action_dim = int(load_dataset(args.data).data["action"].shape[1])
        model = model_config(modalities, action_dim, latent_dim=args.latent_dim, taxel_dim=args.taxel_dim,
                             fusion=args.fusion, dim_match=args.dim_match, regulariser=args.regulariser,
                             regularise=args.regularise, plan_cost=args.plan_cost, cnn_widths=args.cnn_widths,
                             pointnet_widths=args.pointnet_widths, image_size=args.image_size)
        config = TrainConfig(data=args.data, out=args.out, model=model, steps=args.steps, batch=args.batch, lr=args.lr,
                             weight_decay=args.weight_decay, horizon=args.horizon, seed=args.seed, device=args.device,
                             val_fraction=args.val_fraction, log_every=args.log_every,
                             checkpoint_every=args.checkpoint_every)
        run = train(config)
    except (ValueError, OSError) as error:
        print(f"cw-train: {error}", file=sys.stderr)
        return 2
    print(f"trained to step {run.step}; checkpoint {latest_checkpoint(args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
