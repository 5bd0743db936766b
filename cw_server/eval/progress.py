"""Episode progress with an ETA, for evaluation jobs, `cw-server evaluate` and batches.

The ETA extrapolates the pace of the episodes played in this process only: episodes
resumed from disk or the store took no time now, and counting them would promise a
resumed run an end far too soon.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class Progress:
    done: int
    total: int
    eta_s: float | None = None  # None until an episode was played in this process
    last: dict | None = field(default=None)  # the last finished episode's record

    def to_dict(self) -> dict:
        """The form of a job's progress in the results store and in `job_status`."""
        return {"done": self.done, "total": self.total, "eta_s": self.eta_s}


class EtaClock:
    """Counts finished episodes of `total`, `done` of which were finished before it started."""

    def __init__(self, done: int, total: int) -> None:
        self.done, self.total = done, total
        self.resumed = done
        self.started = time.monotonic()

    def progress(self, last: dict | None = None) -> Progress:
        played = self.done - self.resumed
        eta = None
        if played > 0:
            eta = (time.monotonic() - self.started) / played * (self.total - self.done)
        return Progress(done=self.done, total=self.total, eta_s=eta, last=last)

    def advance(self, count: int = 1, last: dict | None = None) -> Progress:
        self.done += count
        return self.progress(last)

