"""Scale-out benchmark: episodes/s of one evaluation job played by the local backend and by
the Ray backend with 1 and 2 workers, all in this run, and what Ray adds per chunk.

The job: the reference checkpoint (assets/reference) on `--pairs` pairs of offset
`--offset`, planner seed 0, one environment per chunk (`envs=1`, so every pair is one
chunk), one torch thread. Every backend plays the same chunks and must return the same
records (checked: a mismatch is an error, not a figure). Ray is a local instance with
`--cpus` CPUs started here; its start-up is reported apart and not counted in any job.

Per job: wall time from the `evaluate_checkpoint` call (checkpoint loading included) to the
summary, episodes/s = episodes / wall, and the arrival time of each chunk's records. From
those: start-up = time to the first chunk minus the local first chunk (an actor's start:
process, imports, model load from the shipped bytes, simulators); overhead per chunk =
median over chunks 2.. of (Ray gap between consecutive chunks - local gap for the same
chunk), with 1 worker, where chunks play one after the other as locally. The projection
for N nodes uses the measured local cost per control step (chunks 2..), the mean budget of
the four offsets and the Ray overhead per chunk and start-up.

    .venv/bin/python benchmarks/bench_scale.py [--pairs 4] [--offset 12] [--cpus 2]
        [--nodes 1 4 16 64] [--node-cpus 16]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # what the backends' workers run with

import argparse
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cw_server.eval.backends import make_backend
from cw_server.eval.backends.base import Backend
from cw_server.eval.evaluation import Progress, evaluate_checkpoint
from cw_server.eval.spec import EvaluationSpec
from cw_server.paths import REFERENCE_CHECKPOINT, REFERENCE_TASK

FULL_BENCHMARK = 12 * 4 * 100  # tasks x offsets x pairs: one submission, one seed
TIMING = {"plan_ms_median"}
BUDGETS = (15, 30, 45, 60)  # steps of offsets 12, 24, 36, 48


def timed_job(spec: EvaluationSpec, backend: Backend) -> tuple[float, list[float], list[dict]]:
    """(wall s, arrival time of each chunk's records since the start, episode records)."""
    arrivals: list[float] = []
    start = time.perf_counter()

    def progress(_: Progress) -> None:
        arrivals.append(time.perf_counter() - start)

    summary = evaluate_checkpoint(REFERENCE_CHECKPOINT, spec, backend=backend, on_progress=progress)
    wall = time.perf_counter() - start
    assert summary is not None
    return wall, arrivals, [{k: v for k, v in e.items() if k not in TIMING} for e in summary["episodes"]]


def gaps(arrivals: list[float]) -> list[float]:
    return [b - a for a, b in zip([0.0, *arrivals[:-1]], arrivals, strict=True)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=4, help="pairs (= chunks = episodes) of the job")
    parser.add_argument("--offset", type=int, default=12)
    parser.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray instance")
    parser.add_argument("--nodes", type=int, nargs="*", default=[1, 4, 16, 64], help="node counts to project")
    parser.add_argument("--node-cpus", type=int, default=16, help="CPUs per projected node")
    args = parser.parse_args()
    import ray

    spec = EvaluationSpec(task=REFERENCE_TASK, offsets=(args.offset,), pairs_per_offset=args.pairs, envs=1,
                          threads=1)
    episodes = len(spec.pairs())
    print(f"job: {REFERENCE_TASK}, offset {args.offset}, {episodes} pairs, 1 env and 1 thread per chunk; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")

    local_wall, local_arrivals, reference = timed_job(spec, make_backend("local"))
    temp = tempfile.mkdtemp(prefix="cwray-", dir="/tmp")
    clock = time.perf_counter()
    ray.init(num_cpus=args.cpus, include_dashboard=False, _temp_dir=temp, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    ray_start = time.perf_counter() - clock
    try:
        runs = {}
        for workers in (1, 2):
            wall, arrivals, records = timed_job(spec, make_backend("ray", workers=workers))
            if records != reference:
                raise SystemExit(f"ray with {workers} workers played different records than the local backend")
            runs[workers] = (wall, arrivals)
    finally:
        ray.shutdown()
        shutil.rmtree(temp, ignore_errors=True)

    local_gaps = gaps(local_arrivals)
    print(f"\nRay instance start ({args.cpus} CPUs, not counted below): {ray_start:.1f} s")
    print("\n| backend | wall s | episodes/s | first chunk s | later chunks: median s |")
    print("| --- | ---: | ---: | ---: | ---: |")
    rows = [("local (in-process)", local_wall, local_arrivals)] + [
        (f"ray, {w} worker{'s' if w > 1 else ''}", wall, arrivals) for w, (wall, arrivals) in runs.items()]
    for name, wall, arrivals in rows:
        later = statistics.median(gaps(arrivals)[1:]) if len(arrivals) > 1 else float("nan")
        print(f"| {name} | {wall:.1f} | {episodes / wall:.3f} | {arrivals[0]:.1f} | {later:.2f} |")

    one_gaps = gaps(runs[1][1])
    startup = one_gaps[0] - local_gaps[0]
    overhead = statistics.median([r - g for r, g in zip(one_gaps[1:], local_gaps[1:], strict=True)])
    chunk = statistics.median(local_gaps[1:])
    steps = [e["steps"] for e in reference]
    step_cost = sum(local_gaps[1:]) / sum(steps[1:])  # the first chunk also pays for making the simulators
    print(f"\nlocal cost per chunk (1 episode, median of chunks 2..): {chunk:.2f} s; "
          f"per control step: {step_cost:.3f} s ({sum(steps)} steps in all)")
    print(f"Ray start-up per job (first chunk, ray 1 worker - local): {startup:.1f} s")
    print(f"Ray overhead per chunk (1 worker, median of chunks 2.., ray gap - local gap): {overhead:+.2f} s")
    print(f"speed-up of 2 workers over 1: {runs[1][0] / runs[2][0]:.2f}x")

    budget = statistics.mean(BUDGETS)
    print(f"\nProjection: {FULL_BENCHMARK} episodes (one submission), nodes of {args.node_cpus} CPUs, one worker "
          f"per CPU; an episode costs {budget:g} steps (the mean budget: none solved early, an upper bound) at "
          "this run's cost per step, plus the Ray overhead per chunk and one start-up:")
    print("| nodes | workers | episodes/s | hours |")
    print("| ---: | ---: | ---: | ---: |")
    per_chunk = budget * step_cost + max(overhead, 0.0)
    for nodes in args.nodes:
        workers = nodes * args.node_cpus
        seconds = startup + math.ceil(FULL_BENCHMARK / workers) * per_chunk
        print(f"| {nodes} | {workers} | {FULL_BENCHMARK / seconds:.1f} | {seconds / 3600:.2f} |")


if __name__ == "__main__":
    main()
