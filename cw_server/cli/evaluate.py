"""`cw-server evaluate`: score a checkpoint on held-out pairs locally, without a server.

Results are always written: to `--out`, by default to a folder named after the task, the
checkpoint's sha256 and the spec (`cw_eval/<task>-<sha12>-<spec digest>`), so running the
same command again resumes where a killed run stopped, and another spec never collides.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from cw_client.shared.arguments import add_checkpoint, int_list
from cw_client.shared.metrics import table
from cw_client.shared.progress import format_eta
from cw_server.data.pairs import OFFSETS, PAIR_SLICES, PAPER_SLICE
from cw_server.eval.spec import EvaluationSpec
from cw_server.planning.precision import ROLLOUT_PRECISIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint(parser, "checkpoint folder or archive (the reference format or contactworld-onnx/1)")
    parser.add_argument("--task", required=True)
    parser.add_argument("--pairs-per-offset", type=int, default=None,
                        help="the first N pairs per offset (default: all)")
    parser.add_argument("--pair-slice", choices=PAIR_SLICES, default=PAPER_SLICE,
                        help="paper: the paper-protocol pairs (default); contact: the pairs the reach oracle fails "
                             "(pair files from benchmark v4 on)")
    parser.add_argument("--offsets", type=int_list, default=OFFSETS, help="comma-separated goal offsets (default: all)")
    parser.add_argument("--seeds", type=int_list, default=(0,), help="comma-separated planner seeds (default: 0)")
    parser.add_argument("--envs", type=int, default=4, help="environments planned in lockstep")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rollout-precision", choices=ROLLOUT_PRECISIONS, default="float32",
                        help="candidate rollouts in bfloat16 (fast on AVX512-BF16 CPUs) or int8 (about 4x faster "
                             "GRU steps); see cw_server/planning/precision.py")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for metrics_summary.json and the run's results store (results.sqlite), "
                             "which a re-run resumes from "
                             f"(default: {DEFAULT_ROOT}/<task>-<checkpoint sha256>-<spec digest>)")


DEFAULT_ROOT = Path("cw_eval")


def default_out(checkpoint_sha256: str, spec: EvaluationSpec) -> Path:
    """The folder a run of this checkpoint and spec writes to and resumes from."""
    digest = hashlib.sha256(json.dumps(spec.to_dict(), sort_keys=True).encode()).hexdigest()[:8]
    return DEFAULT_ROOT / f"{spec.task}-{checkpoint_sha256[:12]}-{digest}"


def run(args: argparse.Namespace) -> int:
    from cw_server.eval.evaluation import evaluate_checkpoint  # torch: only when evaluating
    from cw_server.eval.progress import Progress
    from cw_server.model.checkpoint import CheckpointError, checkpoint_sha256
    from cw_server.model.onnx.runtime import OnnxRunError

    def progress(p: Progress) -> None:
        if p.last is None:  # the count the run starts from, before an episode ended
            return
        last = p.last
        print(f"\r{p.done}/{p.total} episodes, {format_eta(p.eta_s)} (last: offset {last.get('offset')}, "
              f"{'solved' if last.get('success') else 'not solved'} in {last.get('steps')} steps)",
              end="", file=sys.stderr, flush=True)

    try:
        spec = EvaluationSpec(task=args.task, offsets=args.offsets, pairs_per_offset=args.pairs_per_offset,
                              pair_slice=args.pair_slice, seeds=args.seeds, envs=args.envs, threads=args.threads,
                              rollout_precision=args.rollout_precision)
        out = args.out or default_out(checkpoint_sha256(args.checkpoint), spec)
        summary = evaluate_checkpoint(args.checkpoint, spec, out, on_progress=progress)
    except (CheckpointError, OnnxRunError, KeyError, ValueError, OSError) as error:
        print(f"cw-server evaluate: {error}", file=sys.stderr)
        return 2
    assert summary is not None  # None only when a should_stop callback asked to stop; none is passed
    print(file=sys.stderr)
    print(f"results in {out} (running the same command again resumes there)", file=sys.stderr)
    rate = summary["overall"]["success_rate"]["mean"]
    print(f"{args.task}: success {rate:.1%} (benchmark {summary['benchmark']['version']}, "
          f"checkpoint {summary['submission']['checkpoint_sha256'][:12]})")
    print(table(summary))
    return 0
