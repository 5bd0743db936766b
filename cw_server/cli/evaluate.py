"""`cw-server evaluate`: score a checkpoint on held-out pairs locally, without a server."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cw_client.metrics import table
from cw_server.data.pairs import OFFSETS
from cw_server.eval.spec import EvaluationSpec
from cw_server.planning.precision import ROLLOUT_PRECISIONS


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True,
                        help="checkpoint folder or archive (the reference format or contactworld-onnx/1)")
    parser.add_argument("--task", required=True)
    parser.add_argument("--pairs-per-offset", type=int, default=None,
                        help="the first N pairs per offset (default: all)")
    parser.add_argument("--offsets", type=_ints, default=OFFSETS, help="comma-separated goal offsets (default: all)")
    parser.add_argument("--seeds", type=_ints, default=(0,), help="comma-separated planner seeds (default: 0)")
    parser.add_argument("--envs", type=int, default=4, help="environments planned in lockstep")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rollout-precision", choices=ROLLOUT_PRECISIONS, default="float32",
                        help="candidate rollouts in bfloat16 (fast on AVX512-BF16 CPUs) or int8 (about 4x faster "
                             "GRU steps); see cw_server/planning/precision.py")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for metrics_summary.json and episodes.jsonl; re-running resumes there")


def run(args: argparse.Namespace) -> int:
    from cw_server.eval.evaluation import Progress, evaluate_checkpoint  # torch: only when evaluating
    from cw_server.model.checkpoint import CheckpointError
    from cw_server.model.onnx.runtime import OnnxRunError

    def progress(p: Progress) -> None:
        last = p.last or {}
        print(f"\r{p.done}/{p.total} episodes (last: offset {last.get('offset')}, "
              f"{'solved' if last.get('success') else 'not solved'} in {last.get('steps')} steps)",
              end="", file=sys.stderr, flush=True)

    try:
        spec = EvaluationSpec(task=args.task, offsets=args.offsets, pairs_per_offset=args.pairs_per_offset,
                              seeds=args.seeds, envs=args.envs, threads=args.threads,
                              rollout_precision=args.rollout_precision)
        summary = evaluate_checkpoint(args.checkpoint, spec, args.out, on_progress=progress)
    except (CheckpointError, OnnxRunError, KeyError, ValueError, FileNotFoundError) as error:
        print(f"cw-server evaluate: {error}", file=sys.stderr)
        return 2
    print(file=sys.stderr)
    rate = summary["overall"]["success_rate"]["mean"]
    print(f"{args.task}: success {rate:.1%} (benchmark {summary['benchmark']['version']}, "
          f"checkpoint {summary['submission']['checkpoint_sha256'][:12]})")
    print(table(summary))
    return 0
