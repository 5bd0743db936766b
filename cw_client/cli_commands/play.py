"""`cw play --task T --policy zero|random`: an action-stream run of benchmark pairs through
sessions, scored with the standard metrics; a baseline any policy process can be held to."""
from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cw_client.cli_commands.common import int_list, positive_int, server_command
from cw_client.client import Client
from cw_client.jobs import Policy, play_benchmark
from cw_client.jsonfile import write_json
from cw_client.metrics import table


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


def _print_record(record: dict) -> None:
    outcome = f"solved in {record['steps']} steps" if record["success"] else f"not solved in {record['steps']} steps"
    print(f"offset {record['offset']:>2} pair {record['pair']:>3}: {outcome}, object error "
          f"{100 * record['final_errors']['object_position_m']:.1f} cm", flush=True)


def _run(args: argparse.Namespace, client: Client) -> int:
    shape = tuple(client.task_spec(args.task)["action"]["shape"])
    policy = POLICIES[args.policy](shape, args.seed)
    summary = play_benchmark(client, args.task, policy, offsets=args.offsets, pairs_per_offset=args.pairs_per_offset,
                             seed=args.seed, on_record=_print_record)
    print(table(summary))
    if args.out is not None:
        write_json(args.out, summary)
    return 0


COMMAND = server_command("play benchmark pairs with a baseline policy and score them", _arguments, _run)
