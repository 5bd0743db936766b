"""`cw play --task T --policy zero|random`: an action-stream run of benchmark pairs, scored
with the standard metrics; a baseline any policy process can be held to. With `--scored
--name N` the server records the run and stores it as a job (`cw results` lists it);
without, practice sessions are scored here and nothing is stored."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cw_client.cli_commands.common import positive_int, server_command
from cw_client.client import Client
from cw_client.jobs import Policy, play_benchmark, play_scored
from cw_client.shared.arguments import int_list
from cw_client.shared.jsonfile import write_json
from cw_client.shared.metrics import table


def zero_policy(shape: tuple[int, ...], seed: int) -> Policy:
    action = np.zeros(shape, dtype=np.float32)

    def zero(obs: dict, info: dict) -> np.ndarray:
        return action

    return zero


def random_policy(shape: tuple[int, ...], seed: int) -> Policy:
    """Uniform in [-1, 1]; one generator seeded once, so a run is reproducible."""
    rng = np.random.default_rng(seed)

    def random(obs: dict, info: dict) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)

    return random


POLICIES: dict[str, Callable[[tuple[int, ...], int], Policy]] = {"zero": zero_policy, "random": random_policy}


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True)
    parser.add_argument("--policy", choices=sorted(POLICIES), required=True)
    parser.add_argument("--pairs-per-offset", type=positive_int, help="first N pairs of each offset (default all)")
    parser.add_argument("--offsets", type=int_list, help="comma-separated, e.g. 12,24 (default all)")
    parser.add_argument("--seed", type=int, default=0, help="environment seed and random policy seed")
    parser.add_argument("--out", type=Path, help="write the metrics summary JSON here")
    parser.add_argument("--scored", action="store_true",
                        help="a server-recorded run (run_begin): stored as a job and listed by `cw results`")
    parser.add_argument("--name", help="the scored run's name (needed with --scored)")
    parser.add_argument("--modalities", default="pointcloud,tactile_force_field_right",
                        help="observation keys the server sends (comma-separated)")


def _print_record(record: dict) -> None:
    outcome = f"solved in {record['steps']} steps" if record["success"] else f"not solved in {record['steps']} steps"
    print(f"offset {record['offset']:>2} pair {record['pair']:>3}: {outcome}, object error "
          f"{100 * record['final_errors']['object_position_m']:.1f} cm", flush=True)


def _run(args: argparse.Namespace, client: Client) -> int:
    shape = tuple(client.task_spec(args.task)["action"]["shape"])
    policy = POLICIES[args.policy](shape, args.seed)
    modalities = [key.strip() for key in args.modalities.split(",") if key.strip()]
    if args.scored:
        if not args.name:
            print("cw play: --scored needs --name", file=sys.stderr)
            return 2
        summary = play_scored(client, args.task, policy, name=args.name, modalities=modalities, offsets=args.offsets,
                              pairs_per_offset=args.pairs_per_offset, on_episode=_print_record)
        print(f"stored as job {summary['submission']['job']} ({summary['benchmark']['split']} split, "
              f"{summary['benchmark']['version']})")
    else:
        summary = play_benchmark(client, args.task, policy, offsets=args.offsets,
                                 pairs_per_offset=args.pairs_per_offset, seed=args.seed, modalities=modalities,
                                 on_record=_print_record)
    print(table(summary))
    if args.out is not None:
        write_json(args.out, summary)
    return 0


COMMAND = server_command("play benchmark pairs with a baseline policy and score them", _arguments, _run)
