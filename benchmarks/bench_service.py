"""Service benchmark: steps/s in-process against over loopback through `cw-server serve`.

Every figure is measured in this run, including its baseline:
  * single client, same task and pair (insertion_usb, offset 48, pair 0: budget 60, zero
    actions), first with ["pointcloud", "tactile_force_field_right"], then with all six
    observation keys (both cameras, the point cloud, tactile RGB, depth and force field of
    both fingers):
      in-process: cw_server.eval.stream.StreamEpisode.step, the exact code a session
                  worker runs;
      loopback:   the thin client (cw_client.client.Client: a REQ socket, protocol-v1
                  `step` requests, observations decoded to numpy) to a server subprocess;
    `--steps` timed steps per path, in `--rounds` alternating rounds (the machine is shared,
    so a slow spell hits both paths); steps/s from the total time and from the median step,
    and the ratio loopback / in-process of each (target >= 0.9). Resets are not timed.
    The loopback path is measured twice, against a plain server and against a second one
    run with `--auth` (CURVE encryption and authentication, keys made for this run), each
    compared with its own in-process rounds;
  * where a loopback step's time goes, from the same rounds (Linux: /proc/PID/task/*/schedstat
    and status): per step, the CPU time and the run-queue wait (runnable, not running) of
    the client (this process, its ZeroMQ thread included), the server process (loop and
    ZeroMQ thread) and the session worker, and how often each was woken (voluntary context
    switches), beside the CPU and wait of the in-process steps;
  * a per-step cost breakdown for the same observations: packing a step reply (what the
    worker adds), unpacking it (what the client adds), and the rest of the round trip
    (pipe + server loop + ZeroMQ);
  * throughput: total steps/s of 1, 4 and 8 concurrent clients (one thread, REQ socket and
    session each, point cloud + force field), each client stepping `--concurrent-steps`
    times after a common barrier (after 3 untimed warm-up steps each), median of
    `--repeats` rounds.

The server is a subprocess on a free loopback port (cw_server/service/launcher.py), started with
`--spare-workers 8`; every measurement starts once the server's worker processes are idle
(an `open` makes the server start a replacement spare, whose imports would otherwise
compete with the timed steps). Not pinned: the client, the server loop and the session
worker are three processes. Run from the repository root:

    .venv/bin/python benchmarks/bench_service.py [--steps 300] [--rounds 10] [--repeats 3] [--concurrent-steps 60]
        [--clients 1 4 8 | --clients]   (no client counts: skip the throughput table)
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # what a session worker sets for itself

import argparse
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cw_client.client import Client
from cw_client.keys import client_key_pair, server_public_key
from cw_client.shared.modalities import ALL_MODALITIES, POINTCLOUD, tactile_force_field_key
from cw_client.shared.protocol import pack, reply_ok, unpack
from cw_server.eval.stream import StreamEpisode
from cw_server.service.key_files import write_key_pair
from cw_server.service.launcher import ServerProcess
from tests.service.wire import children, wait_children_idle

TASK, OFFSET, PAIR = "insertion_usb", 48, 0
PC_FF = (POINTCLOUD, tactile_force_field_key("right"))
ACTION = [0.0] * 6


class Session:
    """One session through the thin client (`cw_client.client.Client`), as a user's code holds it."""

    def __init__(self, address: str, modalities: tuple[str, ...], pair: int = PAIR, curve: tuple | None = None) -> None:
        keys = {} if curve is None else {"server_key": curve[0], "client_key": curve[1]}
        self.client = Client(address, timeout_s=300.0, retries=0, name="bench", **keys)
        opened = self.client.open_session(TASK, OFFSET, pair, modalities=modalities)
        self.session, self.budget, self.t = opened["session"], opened["budget"], None

    def reset(self) -> None:
        self.t = self.client.reset(self.session)["t"]

    def step(self) -> dict:
        body = self.client.step(self.session, ACTION)
        assert body["t"] == self.t + 1
        self.t = body["t"]
        return body

    def close(self) -> None:
        self.client.close_session(self.session)
        self.client.close()


def timed_steps(reset, step, done, steps: int) -> list[float]:
    """Seconds of each of `steps` step calls (episodes restarted untimed when done)."""
    spent = []
    for _ in range(steps):
        if done():
            reset()
        start = time.perf_counter()
        step()
        spent.append(time.perf_counter() - start)
    return spent


def episode_over(episode: StreamEpisode) -> bool:
    """True before the first reset and once the episode has ended (success or budget)."""
    record = episode.episode.record
    return record is None or record.done


def in_process_round(episode: StreamEpisode, steps: int) -> list[float]:
    return timed_steps(episode.reset, lambda: episode.step(ACTION), lambda: episode_over(episode), steps)


def loopback_round(client: Session, steps: int) -> list[float]:
    return timed_steps(client.reset, client.step, lambda: client.t is None or client.t >= client.budget, steps)


def breakdown(modalities: tuple[str, ...], samples: int = 30) -> dict[str, float]:
    """Median ms per step: the step itself, packing its reply, unpacking the frame."""
    episode = StreamEpisode(TASK, OFFSET, PAIR, modalities)
    episode.reset()
    step_ms, pack_ms, unpack_ms, size = [], [], [], 0
    try:
        for _ in range(samples):
            start = time.perf_counter()
            result = episode.step(ACTION)
            step_ms.append(1e3 * (time.perf_counter() - start))
            start = time.perf_counter()
            frame = pack(reply_ok("bench-1", result))
            pack_ms.append(1e3 * (time.perf_counter() - start))
            start = time.perf_counter()
            unpack(frame)
            unpack_ms.append(1e3 * (time.perf_counter() - start))
            size = len(frame)
            if result["done"]:
                episode.reset()
    finally:
        episode.close()
    return {"step": statistics.median(step_ms), "pack": statistics.median(pack_ms),
            "unpack": statistics.median(unpack_ms), "bytes": size}


def sched(pid: int) -> tuple[float, float, int]:
    """(CPU seconds, run-queue wait seconds, voluntary context switches) of all threads of PID
    so far; zeros where /proc does not say (not Linux, or the process is gone)."""
    cpu = wait = 0.0
    woken = 0
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0.0, 0.0, 0
    for task in tasks:
        try:
            run_ns, wait_ns, _ = Path(f"/proc/{pid}/task/{task}/schedstat").read_text().split()
            status = Path(f"/proc/{pid}/task/{task}/status").read_text()
        except (OSError, ValueError):
            continue
        cpu, wait = cpu + int(run_ns) / 1e9, wait + int(wait_ns) / 1e9
        woken += next((int(line.split()[1]) for line in status.splitlines()
                       if line.startswith("voluntary_ctxt_switches")), 0)
    return cpu, wait, woken


class Sched:
    """Sums of `sched` deltas over timed rounds, per process name."""

    def __init__(self) -> None:
        self.total: dict[str, list[float]] = {}

    def around(self, pids: dict[str, int], run):
        before = {name: sched(pid) for name, pid in pids.items()}
        result = run()
        for name, pid in pids.items():
            after = sched(pid)
            row = self.total.setdefault(name, [0.0, 0.0, 0.0])
            for i in range(3):
                row[i] += after[i] - before[name][i]
        return result

    def per_step(self, name: str, steps: int) -> tuple[float, float, float]:
        """(CPU ms, wait ms, wake-ups) per step of `name`."""
        cpu, wait, woken = self.total.get(name, [0.0, 0.0, 0.0])
        return 1e3 * cpu / steps, 1e3 * wait / steps, woken / steps


def settle(server: ServerProcess) -> None:
    """Wait until the spare workers an `open` made the server start have finished importing."""
    wait_children_idle(server.process.pid, quiet_s=1.0)


def compare(server: ServerProcess, modalities: tuple[str, ...], steps: int, rounds: int) -> dict:
    """Both paths in alternating rounds (the machine is shared: slow spells hit both alike)."""
    episode = StreamEpisode(TASK, OFFSET, PAIR, modalities)
    client = Session(server.address, modalities, curve=server.curve)
    settle(server)
    per_round = max(1, steps // rounds)
    me, loop = os.getpid(), server.process.pid
    processes = {"client": me, "server": loop, **{f"child {pid}": pid for pid in children(loop)}}
    spent = Sched()
    try:
        in_process_round(episode, 5)  # warm-up, both paths
        loopback_round(client, 5)
        local, remote = [], []
        for _ in range(rounds):
            local += spent.around({"in-process": me}, lambda: in_process_round(episode, per_round))
            remote += spent.around(processes, lambda: loopback_round(client, per_round))
    finally:
        episode.close()
        client.close()
    busiest = max((name for name in spent.total if name.startswith("child")), key=lambda n: spent.total[n][0],
                  default=None)  # the session worker: the server's other children are idle spares
    where = {name: spent.per_step(name, len(local)) for name in ("in-process", "client", "server")}
    where["worker"] = spent.per_step(busiest, len(local)) if busiest else (0.0, 0.0, 0.0)
    return {"steps": len(local), "where": where,
            "in_process": len(local) / sum(local), "loopback": len(remote) / sum(remote),
            "in_process_median": 1.0 / statistics.median(local), "loopback_median": 1.0 / statistics.median(remote),
            "in_process_ms": 1e3 * statistics.median(local), "loopback_ms": 1e3 * statistics.median(remote)}


def _client_round(session: Session, steps: int, barrier: threading.Barrier, failures: list) -> None:
    try:
        barrier.wait()
        for _ in range(steps):
            session.step()
    except BaseException as error:  # noqa: BLE001 - re-raised by the main thread
        failures.append(error)


def throughput(server: ServerProcess, clients: int, steps: int, repeats: int) -> dict:
    sessions = [Session(server.address, PC_FF, pair=i) for i in range(clients)]
    rates = []
    try:
        for session in sessions:  # warm-up: the first steps of a new environment are slower
            session.reset()
            for _ in range(3):
                session.step()
        settle(server)
        for _ in range(repeats):
            for session in sessions:
                session.reset()  # untimed: every client has `steps` <= budget steps left
            barrier = threading.Barrier(clients + 1)
            failures: list[BaseException] = []
            threads = [threading.Thread(target=_client_round, args=(s, steps, barrier, failures)) for s in sessions]
            for thread in threads:
                thread.start()
            barrier.wait()
            start = time.perf_counter()
            for thread in threads:
                thread.join()
            wall = time.perf_counter() - start
            if failures:
                raise failures[0]
            rates.append(clients * steps / wall)
    finally:
        for session in sessions:
            session.close()
    return {"total": statistics.median(rates), "rounds": rates}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps per path and observation set")
    parser.add_argument("--rounds", type=int, default=10, help="alternating in-process / loopback rounds")
    parser.add_argument("--repeats", type=int, default=3, help="throughput rounds per client count")
    parser.add_argument("--concurrent-steps", type=int, default=60,
                        help="steps per client per throughput round (at most the budget, 60)")
    parser.add_argument("--clients", type=int, nargs="*", default=[1, 4, 8])
    args = parser.parse_args()
    if not 0 < args.concurrent_steps <= 60:
        parser.error("--concurrent-steps must be in 1..60 (one episode of offset 48)")

    with tempfile.TemporaryDirectory(prefix="bench_service_") as state:
        spares = str(max(args.clients or [1]))
        server = ServerProcess(Path(state) / "plain", "--spare-workers", spares, "--job-threads", "1").start()
        secure = curve_server(Path(state) / "curve")
        try:
            settle(server)
            settle(secure)
            print(f"task {TASK}, offset {OFFSET}, pair {PAIR}, zero actions; servers {server.address} (plain), "
                  f"{secure.address} (CURVE); {os.cpu_count()} CPUs; {args.steps} steps per path in {args.rounds} "
                  "alternating rounds")
            print()
            print("| observations | CURVE | in-process steps/s | loopback steps/s | loopback / in-process "
                  "| median step ms in-process / loopback | ratio of medians |")
            print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
            where: dict[tuple[str, str], dict] = {}
            for label, modalities in (("pointcloud + force field (right)", PC_FF), ("all six", ALL_MODALITIES)):
                for security, target in (("off", server), ("on", secure)):
                    r = compare(target, modalities, args.steps, args.rounds)
                    print(f"| {label} | {security} | {r['in_process']:.1f} | {r['loopback']:.1f} | "
                          f"{r['loopback'] / r['in_process']:.3f} | {r['in_process_ms']:.2f} / {r['loopback_ms']:.2f} "
                          f"| {r['loopback_median'] / r['in_process_median']:.3f} |", flush=True)
                    where[(label, security)] = r["where"]
            print()
            print("Where a step's time goes (per step, the same rounds): CPU ms / run-queue wait ms / wake-ups")
            print()
            print("| observations | CURVE | in-process | loopback: client | server | session worker "
                  "| chain CPU beyond the in-process step |")
            print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
            for (label, security), parts in where.items():
                cells = [f"{cpu:.2f} / {wait:.2f} / {woken:.1f}" for cpu, wait, woken in
                         (parts[name] for name in ("in-process", "client", "server", "worker"))]
                extra = parts["client"][0] + parts["server"][0] + parts["worker"][0] - parts["in-process"][0]
                print(f"| {label} | {security} | {' | '.join(cells)} | {extra:.2f} |", flush=True)
            secure.stop()
            print()
            print("| observations | reply bytes | step ms | pack reply ms | unpack reply ms |")
            print("| --- | ---: | ---: | ---: | ---: |")
            for label, modalities in (("pointcloud + force field (right)", PC_FF), ("all six", ALL_MODALITIES)):
                parts = breakdown(modalities)
                print(f"| {label} | {parts['bytes']} | {parts['step']:.2f} | {parts['pack']:.3f} | "
                      f"{parts['unpack']:.3f} |", flush=True)
            print()
            print("| concurrent clients (pc + ff) | total steps/s | per client | rounds |")
            print("| ---: | ---: | ---: | --- |")
            for clients in args.clients:
                result = throughput(server, clients, args.concurrent_steps, args.repeats)
                print(f"| {clients} | {result['total']:.1f} | {result['total'] / clients:.1f} | "
                      f"{', '.join(f'{r:.1f}' for r in result['rounds'])} |", flush=True)
        finally:
            secure.stop()
            status = server.stop()
            if status != 0:
                print(f"server exited with status {status}:\n{server.log()[-2000:]}", file=sys.stderr)


def curve_server(state: Path) -> ServerProcess:
    """A second server run with --auth: keys for it and one user, made in `state`."""
    auth = state / "auth"
    write_key_pair(auth, "server")
    public, secret = write_key_pair(state / "client", "bench")
    (auth / "users").mkdir(mode=0o700)  # the server trusts no users folder others can reach
    shutil.copy(public, auth / "users" / public.name)
    curve = (server_public_key(auth / "server.key"), client_key_pair(secret))
    return ServerProcess(state, "--spare-workers", "1", "--job-threads", "1", "--auth", str(auth), curve=curve).start()


if __name__ == "__main__":
    main()
