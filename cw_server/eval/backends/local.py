"""The embedded default: units played one after the other in the calling process.

Nothing to set up. On the server every job already runs in its own process (the job
queue's pool, cw_server.service.jobs), so `--job-parallel` jobs use that many cores; a job
whose process dies is restarted by the queue and resumes from its stored episodes. A
batch plays its jobs one after the other through it, baselines and checkpoints alike.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Generator, Iterable

from cw_server.eval.backends.base import ChunkResult, Work
from cw_server.eval.players import player_of


class LocalBackend:
    name = "local"

    def play(self, work: Work, units: Iterable[int],
             on_record: Callable[[dict], None] | None = None) -> Generator[ChunkResult, None, None]:
        """`on_record` hears of each episode as it ends (progress per episode; the chunk's
        result still comes as one ChunkResult). One player (a checkpoint's environments and
        planner, or a baseline's environment) plays every unit of the call."""
        units = list(units)
        if not units:
            return
        chunks = work.spec.chunks()
        player = player_of(work)
        try:
            for unit in units:
                start = time.perf_counter()
                records = player.play(*chunks[unit], on_record=on_record)
                yield ChunkResult(unit=unit, records=records, attempts=1, worker_pid=os.getpid(),
                                  seconds=time.perf_counter() - start)
        finally:
            player.close()

    def describe(self) -> dict:
        return {"name": self.name}

    def close(self) -> None:
        pass
