"""Units played on a Ray cluster by actors that each hold one simulator set and one model.

An actor (`ChunkActor`) is made per worker slot of a job: it receives the checkpoint's
archive bytes from the object store (put there once per job by the server, fetched once
per node), loads them with the full checks into its own model, builds `spec.envs`
environments and then plays unit after unit, so the model is loaded and the simulators
are built once per actor, not per episode. It requests `spec.threads` CPUs from Ray and
runs with BLAS/OpenMP single-threaded and torch at `spec.threads` threads, the numbers a
local run uses, which is what makes a unit's records identical wherever it is played.

Baselines (no model to ship) play in the driver's process, on the local backend.

Progress: `ChunkActor.play` is a Ray streaming generator that yields each episode's record
the moment it ends (`Ended`) and then `Played`; the driver hands every episode to
`on_record` as it arrives (so a job's progress and a batch's progress lines move per
episode, as in-process) and yields the unit's `ChunkResult` once all of it is in. A unit
stays the piece that is stored: episodes of a unit whose worker died are never kept.

Faults: an actor runs one unit at a time, so a killed worker process or node loses only
the unit it was playing. That unit goes back to the front of the queue on a fresh actor,
at most `retries` more times; then `ChunkFailed` ends the job with the last reason. Ray's
own restarts are off (max_restarts=0) so that every attempt is counted here.

The actors import the server's own code: their PYTHONPATH starts with the folder the
server's `cw_server` package is in, which is where a cluster built from one image (or one
install path, docker/compose.ray.yml) has the same code. An actor refuses to start when
its benchmark data differs from the server's.
"""
from __future__ import annotations

import os
import time
from collections import Counter, deque
from collections.abc import Callable, Generator, Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import cw_server
from cw_server.data.pairs import read_manifest
from cw_server.eval.backends.base import (
    SINGLE_THREADED,
    BackendUnavailable,
    ChunkFailed,
    ChunkResult,
    EpisodeKey,
    Work,
    episode_key,
)
from cw_server.eval.spec import EvaluationSpec

DEFAULT_RETRIES = 2  # extra attempts of a unit after its first


class ChunkActor:
    """Lives in a Ray worker process; see the module docstring."""

    def __init__(self, archive: bytes, sha256: str, spec: EvaluationSpec, benchmark_version: str) -> None:
        import torch

        from cw_server.eval.backends.shipped import load_shipped
        from cw_server.eval.players import CheckpointPlayer

        ours = read_manifest()["benchmark_version"]
        if ours != benchmark_version:
            raise RuntimeError(f"this worker node has benchmark {ours}, the server {benchmark_version}: "
                               "install the same version on every node")
        torch.set_num_threads(spec.threads)
        self.chunks = spec.chunks()
        self.player = CheckpointPlayer(load_shipped(archive, sha256, threads=spec.threads), spec)

    def play(self, unit: int) -> Iterator[Ended | Played]:
        """A streaming generator (Ray streams each yield to the driver at once): every
        episode of the unit as it ends, then the unit's `Played`."""
        start = time.perf_counter()
        for index, record in self.player.episodes(*self.chunks[unit]):
            yield Ended(index, record)
        yield Played(os.getpid(), time.perf_counter() - start)


class Ended(NamedTuple):
    """An episode of the unit in flight ended (`position` in the unit's pairs)."""

    position: int
    record: dict


class Played(NamedTuple):
    """The unit in flight is played: by process `pid`, in `seconds`."""

    pid: int
    seconds: float


class InFlight(NamedTuple):
    """A unit being played: by `actor`, its records filled in as its episodes end."""

    actor: Any
    unit: int
    records: list[dict]


def _reason(error: Exception) -> str:
    """One line saying why an attempt failed (a Ray error's text is a whole traceback)."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, Exception):
        return f"{type(cause).__name__}: {cause}"[:500]
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return f"{type(error).__name__}: {lines[-1] if lines else ''}"[:500]


class RayBackend:
    """Units of each job spread over up to `workers` actors (default: the cluster's CPUs
    divided by the CPUs a unit asks for). Connects to `address` (ray.init's: "auto", a
    head's host:port, or None for RAY_ADDRESS or a new local instance) unless this process
    is connected already."""

    name = "ray"

    def __init__(self, address: str | None = None, *, workers: int | None = None,
                 retries: int = DEFAULT_RETRIES) -> None:
        try:
            import ray
        except ImportError:
            raise BackendUnavailable("the ray backend needs Ray: pip install '.[cluster]'") from None
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1; got {workers}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0; got {retries}")
        self.ray, self.workers, self.retries = ray, workers, retries
        self.owns_connection = not ray.is_initialized()
        if self.owns_connection:
            try:
                ray.init(address=address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise BackendUnavailable(f"cannot reach the Ray cluster at {address or 'RAY_ADDRESS'}: {error}") \
                    from None
        self.actor_class = ray.remote(max_restarts=0)(ChunkActor)
        code = str(Path(cw_server.__file__).resolve().parent.parent)
        self.runtime_env = {"env_vars": {**SINGLE_THREADED, "PYTHONPATH": code}}

    def slots(self, spec: EvaluationSpec) -> int:
        if self.workers is not None:
            return self.workers
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)) // spec.threads)

    def play(self, work: Work, units: Iterable[int],
             on_record: Callable[[dict], None] | None = None) -> Generator[ChunkResult, None, None]:
        """`on_record` hears of each episode as its actor reports it ended, once per episode
        even when its unit is played again after a lost worker. A baseline (which loads no
        model and reads what only this process has) plays here, as on the local backend."""
        if work.baseline is not None:
            from cw_server.eval.backends.local import LocalBackend

            yield from LocalBackend().play(work, units, on_record=on_record)
            return
        ray = self.ray
        queue = deque(units)
        if not queue:
            return
        assert work.loaded is not None  # a Work is a baseline or a loaded checkpoint
        loaded = work.loaded
        archive = ray.put(work.archive())
        version = read_manifest()["benchmark_version"]
        sizes = {unit: len(pairs) for unit, (_, pairs) in enumerate(work.spec.chunks())}
        started: list[Any] = []
        heard: set[EpisodeKey] = set()

        def start() -> Any:
            actor = self.actor_class.options(num_cpus=work.spec.threads, runtime_env=self.runtime_env).remote(
                archive, loaded.sha256, work.spec, version)
            started.append(actor)
            return actor

        attempts: Counter[int] = Counter()
        running: dict[Any, InFlight] = {}  # a unit's stream of Ended ... Played -> what it plays
        idle = [start() for _ in range(min(len(queue), self.slots(work.spec)))]

        def dispatch() -> None:
            while idle and queue:
                actor, unit = idle.pop(), queue.popleft()
                attempts[unit] += 1
                running[actor.play.remote(unit)] = InFlight(actor, unit, [{}] * sizes[unit])

        try:
            while queue or running:
                dispatch()
                (stream,), _ = ray.wait(list(running), num_returns=1)
                flight = running[stream]
                try:
                    item = ray.get(next(stream))
                except ray.exceptions.RayError as error:  # the worker died, or the unit raised
                    del running[stream]
                    ray.kill(flight.actor)
                    if attempts[flight.unit] > self.retries:
                        raise ChunkFailed(work.job, flight.unit, attempts[flight.unit], _reason(error)) from None
                    queue.appendleft(flight.unit)
                    idle.append(start())
                    continue
                if isinstance(item, Ended):
                    flight.records[item.position] = item.record
                    key = episode_key(work.job, item.record)
                    if on_record is not None and key not in heard:
                        on_record(item.record)
                    heard.add(key)
                    continue
                del running[stream]
                idle.append(flight.actor)
                dispatch()  # the next unit starts before this one's records are stored
                yield ChunkResult(unit=flight.unit, records=flight.records, attempts=attempts[flight.unit],
                                  worker_pid=item.pid, seconds=item.seconds)
        finally:
            for actor in started:
                ray.kill(actor)

    def describe(self) -> dict:
        return {"name": self.name, "workers": self.workers, "retries": self.retries,
                "cluster_cpus": float(self.ray.cluster_resources().get("CPU", 0.0))}

    def close(self) -> None:
        if self.owns_connection:
            self.ray.shutdown()
