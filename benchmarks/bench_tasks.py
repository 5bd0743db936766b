"""Task and benchmark-pair figures (issue 3), per task, all measured in this run:

  * expert: completion rate of the noisy expert over training-split seeds, episode length,
    and collection speed (control steps/s with no observations);
  * replay: fraction of held-out pairs that replaying the held-out actions from the
    restored initial state solves (the benchmark's determinism; target >= 90 %);
  * baselines (`cw_server.eval.baselines`): fraction solved within the budget by zero
    actions, by holding still with the pair's gripper command, and by uniform random
    actions (the benchmark must not be trivial); no pair may be solved at step 0.

    python benchmarks/bench_tasks.py [--tasks all] [--seeds 20] [--baseline-pairs 25] [--workers 2]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cw_server import make_env, success
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import EXPERT_NOISE, OFFSETS, load_pairs
from cw_server.data.splits import Split, episode_seed
from cw_server.eval.baselines import BASELINES
from cw_server.eval.play import play_pair, replay_actions

BLIND = ("zero", "hold", "random")  # the baselines that need no observation (replay is measured above)
from cw_server.sim.state import SimState
from cw_server.tasks.registry import TASKS


def _expert(task_id: str, seeds: int) -> dict:
    env = make_env(task_id)
    completed, lengths, steps, start = 0, [], 0, time.perf_counter()
    try:
        for index in range(seeds):
            episode = run_expert_episode(env, episode_seed(Split.TRAIN, index), EXPERT_NOISE,
                                         env.task.spec.max_episode_steps)
            steps += episode.steps
            if episode.completed:
                completed += 1
                lengths.append(episode.steps)
    finally:
        env.close()
    return {"expert_rate": completed / seeds, "length_mean": float(np.mean(lengths)) if lengths else 0.0,
            "length_min": min(lengths, default=0), "length_max": max(lengths, default=0),
            "steps_per_s": steps / (time.perf_counter() - start)}


def _pairs(task_id: str, baseline_pairs: int) -> dict:
    pairs = load_pairs(task_id)
    env = make_env(task_id)
    rng = np.random.default_rng(0)
    replayed, at_start, baseline_total = 0, 0, 0
    solved = {name: 0 for name in BLIND}
    try:
        like = env.get_state()
        for pair in pairs:
            at_start += success(SimState.from_vector(pair.initial_state, like=like), pair.goal)
            replayed += play_pair(env, pair, replay_actions(pair), steps=pair.offset).success
        for offset in OFFSETS:
            for pair in pairs.with_offset(offset)[:baseline_pairs]:
                baseline_total += 1
                initial = SimState.from_vector(pair.initial_state, like=like)
                for name in BLIND:
                    policy = BASELINES[name].make(pair, initial, {}, rng)
                    solved[name] += play_pair(env, pair, lambda t, policy=policy: policy(t, {})).success
    finally:
        env.close()
    return {"pairs": len(pairs), "replay_rate": replayed / len(pairs), "baseline_pairs": baseline_total,
            "solved_at_start": at_start, **{f"{name}_rate": n / baseline_total for name, n in solved.items()}}


def _measure(job: tuple[str, int, int]) -> tuple[str, dict]:
    task_id, seeds, baseline_pairs = job
    return task_id, {**_expert(task_id, seeds), **_pairs(task_id, baseline_pairs)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--seeds", type=int, default=20, help="training-split seeds per task for the expert figures")
    parser.add_argument("--baseline-pairs", type=int, default=25, help="pairs per offset for zero/random actions")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    task_ids = sorted(TASKS) if args.tasks == "all" else args.tasks.split(",")
    jobs = [(task_id, args.seeds, args.baseline_pairs) for task_id in task_ids]
    with ProcessPoolExecutor(args.workers) as pool:
        results = dict(pool.map(_measure, jobs))
    print(f"{'task':<28}{'expert':>8}{'len mean':>9}{'min-max':>9}{'steps/s':>9}{'replay':>8}"
          + "".join(f"{name:>8}" for name in BLIND) + f"{'at t=0':>7}")
    for task_id in task_ids:
        r = results[task_id]
        print(f"{task_id:<28}{r['expert_rate']:>8.0%}{r['length_mean']:>9.0f}{r['length_min']:>5}-{r['length_max']:<3}"
              f"{r['steps_per_s']:>9.0f}{r['replay_rate']:>8.1%}"
              + "".join(f"{r[name + '_rate']:>8.0%}" for name in BLIND) + f"{r['solved_at_start']:>7}")
    print(f"(expert over {args.seeds} training seeds per task with noise {EXPERT_NOISE}; replay over all pairs; "
          f"baselines over {args.baseline_pairs} pairs per offset; steps/s on one core per worker, "
          f"{args.workers} workers)")


if __name__ == "__main__":
    main()
