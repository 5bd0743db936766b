"""`cw-server serve`: run the evaluation server (protocol v1, docs/protocol.md)."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from cw_client.protocol import DEFAULT_ADDRESS
from cw_server.service.server import Server, ServerConfig

DEFAULTS = ServerConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bind", default=DEFAULT_ADDRESS,
                        help="ZeroMQ address (default: loopback only; use tcp://0.0.0.0:PORT to accept others)")
    parser.add_argument("--state-dir", type=Path, default=DEFAULTS.state_dir,
                        help="jobs, results and uploads live here and survive restarts")
    parser.add_argument("--max-sessions", type=int, default=DEFAULTS.max_sessions)
    parser.add_argument("--idle-timeout", type=float, default=DEFAULTS.idle_timeout_s,
                        help="seconds without traffic after which a session or upload is dropped")
    parser.add_argument("--spare-workers", type=int, default=DEFAULTS.spare_workers,
                        help="session processes started ahead of `open`")
    parser.add_argument("--job-parallel", type=int, default=DEFAULTS.job_parallel, help="evaluations run at once")
    parser.add_argument("--job-threads", type=int, default=DEFAULTS.job_threads, help="torch threads per evaluation")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    config = ServerConfig(bind=args.bind, state_dir=args.state_dir, max_sessions=args.max_sessions,
                          idle_timeout_s=args.idle_timeout, spare_workers=args.spare_workers,
                          job_parallel=args.job_parallel, job_threads=args.job_threads)
    Server(config).serve_forever()
    return 0
