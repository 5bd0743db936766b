"""The embedded default: units played one after the other in the calling process.

Nothing to set up. On the server every job already runs in its own process (the job
queue's pool, cw_server.service.jobs), so `--job-parallel` jobs use that many cores; a job
whose process dies is restarted by the queue and resumes from its stored episodes.
"""
from __future__ import annotations

import os
import time
from collections.abc import Callable, Generator, Iterable

from cw_server.eval.backends.base import ChunkResult, Work
from cw_server.eval.players import CheckpointPlayer


class LocalBackend:
    name = "local"

    def play(self, work: Work, units: Iterable[int],
             on_record: Callable[[dict], None] | None = None) -> Generator[ChunkResult, None, None]:
        """`on_record` hears of each episode as it ends (progress per episode; the chunk's
        result still comes as one ChunkResult)."""
        units = list(units)
        if not units:
            return
        chunks = work.spec.chunks()
        player = CheckpointPlayer(work.loaded, work.spec)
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
