"""Loopback before and after a change, in the same run: two servers from two source trees, alternating rounds.

On a loaded 2-core machine the in-process step rate moves by 2x between runs minutes apart
(benchmarks/RESULTS.md, "Loopback overhead (issue 21)"), so a before/after from separate runs
of bench_service.py says little. This script starts one server from `--baseline DIR` (a
checkout of the earlier commit, e.g. `git worktree add /tmp/before 08a8a64`) and one from this
checkout, and steps both in the same alternating rounds as the in-process episode
(cw_server.eval.stream.StreamEpisode, this checkout's code) on insertion_usb, offset 48,
pair 0, zero actions, through this checkout's thin client (`cw_client.client.Client`). Path
"before, copying client" is the baseline server through a client that copies each reply out
of ZeroMQ before decoding it, as the client did before issue 21: together, what a user had.

Per path and observation set: steps/s from the total time, the median step, loopback /
in-process of both, and per step the CPU ms, run-queue wait ms and wake-ups of the client,
server and session worker (bench_service.Sched). Resets are not timed. Run from the
repository root:

    .venv/bin/python benchmarks/bench_loopback_ab.py --baseline /tmp/before [--steps 300] [--rounds 10]
        [--only pcff|all]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # what a session worker sets for itself

import argparse
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import zmq
from bench_service import ACTION, OFFSET, PAIR, PC_FF, TASK, Sched, in_process_round, timed_steps

from cw_client.client import Client
from cw_client.shared.modalities import ALL_MODALITIES
from cw_server.eval.stream import StreamEpisode
from cw_server.service.launcher import ServerProcess, free_port
from tests.service.wire import children, wait_children_idle


class Served:
    """`cw-server serve` run from the source tree `root` (its own cw_server and cw_client)."""

    def __init__(self, root: Path, state: Path) -> None:
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        state.mkdir(parents=True)
        env = {**os.environ, "PYTHONPATH": str(root), "PYTHONUNBUFFERED": "1"}
        with open(state / "server.log", "ab") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "cw_server.cli.main", "serve", "--bind", self.address, "--state-dir", str(state),
                 "--spare-workers", "1", "--job-threads", "1"], cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)
        probe = ServerProcess(state, port=self.port)
        deadline = time.monotonic() + 120
        while not probe.ping():
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the server from {root} did not start:\n{(state / 'server.log').read_text()}")
            time.sleep(0.3)

    def stop(self) -> None:
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(60)


class _CopyingSocket:
    """A REQ socket whose replies are copied out of ZeroMQ's message first (the client before issue 21)."""

    def __init__(self, sock: zmq.Socket) -> None:
        self._sock = sock

    def recv(self, *args, **kwargs):
        return zmq.Frame(bytes(self._sock.recv()))

    def __getattr__(self, name: str):
        return getattr(self._sock, name)


class CopyingClient(Client):
    def _connect(self):
        return _CopyingSocket(super()._connect())  # type: ignore[return-value]


class LoopbackPath:
    """One loopback path: a session through `client_type` to `served`."""

    def __init__(self, label: str, served: Served, client_type: type[Client], modalities: tuple[str, ...]) -> None:
        self.label, self.served = label, served
        self.client = client_type(served.address, timeout_s=300.0, retries=0, name="bench-ab")
        opened = self.client.open_session(TASK, OFFSET, PAIR, modalities=modalities)
        self.session, self.budget, self.t = opened["session"], opened["budget"], None
        self.steps: list[float] = []

    def reset(self) -> None:
        self.t = self.client.reset(self.session)["t"]

    def step(self) -> None:
        body = self.client.step(self.session, ACTION)
        assert body["t"] == self.t + 1
        self.t = body["t"]

    def round(self, steps: int) -> list[float]:
        return timed_steps(self.reset, self.step, lambda: self.t is None or self.t >= self.budget, steps)

    def close(self) -> None:
        self.client.close_session(self.session)
        self.client.close()


def compare(servers: dict[str, Served], modalities: tuple[str, ...], steps: int, rounds: int) -> list[tuple]:
    episode = StreamEpisode(TASK, OFFSET, PAIR, modalities)
    paths = [LoopbackPath("before (baseline server, copying client)", servers["before"], CopyingClient, modalities),
             LoopbackPath("before server, this client", servers["before"], Client, modalities),
             LoopbackPath("after (this server, this client)", servers["after"], Client, modalities)]
    for served in servers.values():
        wait_children_idle(served.process.pid, quiet_s=1.0)
    me = os.getpid()
    spent = {path.label: Sched() for path in paths}
    local_spent = Sched()
    per_round = max(1, steps // rounds)
    local: list[float] = []
    try:
        in_process_round(episode, 5)
        for path in paths:
            path.round(5)
        for _ in range(rounds):
            local += local_spent.around({"in-process": me}, lambda: in_process_round(episode, per_round))
            for path in paths:
                loop = path.served.process.pid
                pids = {"client": me, "server": loop, **{f"child {p}": p for p in children(loop)}}
                path.steps += spent[path.label].around(pids, lambda path=path: path.round(per_round))
    finally:
        episode.close()
        for path in paths:
            path.close()
    rows = []
    n = len(local)
    for path in paths:
        acc = spent[path.label]
        worker = max((k for k in acc.total if k.startswith("child")), key=lambda k: acc.total[k][0])
        rows.append((path.label, n / sum(path.steps), statistics.median(path.steps),
                     sum(local) / sum(path.steps), statistics.median(local) / statistics.median(path.steps),
                     acc.per_step("client", n), acc.per_step("server", n), acc.per_step(worker, n)))
    return [("in-process", n / sum(local), statistics.median(local), 1.0, 1.0, local_spent.per_step("in-process", n),
             None, None)] + rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True, help="source tree of the server before the change")
    parser.add_argument("--steps", type=int, default=300, help="timed steps per path and observation set")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--only", choices=("pcff", "all"), help="one observation set")
    args = parser.parse_args()
    sets = [("pointcloud + force field (right)", PC_FF), ("all six", ALL_MODALITIES)]
    if args.only:
        sets = sets[:1] if args.only == "pcff" else sets[1:]
    with tempfile.TemporaryDirectory(prefix="bench_ab_") as state:
        servers = {"before": Served(args.baseline.resolve(), Path(state) / "before"),
                   "after": Served(ROOT, Path(state) / "after")}
        try:
            print(f"task {TASK}, offset {OFFSET}, pair {PAIR}, zero actions; baseline {args.baseline}; "
                  f"{os.cpu_count()} CPUs; {args.steps} steps per path in {args.rounds} alternating rounds; "
                  f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
            for label, modalities in sets:
                rows = compare(servers, modalities, args.steps, args.rounds)
                print(f"\n{label}\n")
                print("| path | steps/s | median ms | loopback / in-process | ratio of medians "
                      "| this process (the step in-process, else the client): CPU ms / wait ms / wake-ups "
                      "| server | session worker |")
                print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
                for name, rate, median, ratio, ratio_median, *parts in rows:
                    cells = ["" if p is None else f"{p[0]:.2f} / {p[1]:.2f} / {p[2]:.1f}" for p in parts]
                    print(f"| {name} | {rate:.1f} | {1e3 * median:.2f} | {ratio:.3f} | {ratio_median:.3f} | "
                          f"{' | '.join(cells)} |", flush=True)
            print(f"\nload average at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        finally:
            for served in servers.values():
                served.stop()


if __name__ == "__main__":
    main()
