"""`cw-server evaluate`: plan with a checkpoint on a task's held-out pairs and print the score."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cw_server.eval.score import ScoreConfig, score_checkpoint, write_summary
from cw_server.model.checkpoint import CheckpointError
from cw_server.planning.cem import CEMConfig
from cw_server.planning.precision import ROLLOUT_PRECISIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="checkpoint folder or archive")
    parser.add_argument("--task", required=True)
    parser.add_argument("--pairs-per-offset", type=int, default=None, help="the first N pairs per offset (default: all)")
    parser.add_argument("--envs", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0, help="planner seed")
    parser.add_argument("--rollout-precision", choices=ROLLOUT_PRECISIONS, default="float32",
                        help="candidate rollouts in bfloat16 (fast on AVX512-BF16 CPUs) or int8 (about 4x faster "
                             "GRU steps); see cw_server/planning/precision.py")
    parser.add_argument("--out", type=Path, default=None, help="write the summary JSON here")


def run(args: argparse.Namespace) -> int:
    config = ScoreConfig(task=args.task, pairs_per_offset=args.pairs_per_offset, envs=args.envs,
                         threads=args.threads, cem=CEMConfig(seed=args.seed, rollout_precision=args.rollout_precision))
    done = [0]

    def progress(record) -> None:
        done[0] += 1
        print(f"\r{done[0]} pairs played (last: offset {record.offset}, {'solved' if record.success else 'not solved'} "
              f"in {record.steps} steps)", end="", file=sys.stderr, flush=True)

    try:
        summary = score_checkpoint(args.checkpoint, config, on_record=progress)
    except (CheckpointError, KeyError, FileNotFoundError) as error:
        print(f"cw-server evaluate: {error}", file=sys.stderr)
        return 2
    print(file=sys.stderr)
    print(f"{args.task}: success {summary['success_rate']:.1%} (benchmark {summary['benchmark_version']})")
    for offset, row in summary["offsets"].items():
        print(f"  offset {offset:>2}: {row['success_rate']:6.1%} of {row['pairs']} pairs, "
              f"object error {row['final_errors']['object_position'] * 100:.1f} cm, plan {row['plan_ms_median']:.0f} ms")
    if args.out:
        write_summary(summary, args.out)
    return 0
