"""Per-user quotas: concurrent sessions, unfinished jobs, submissions per task per day and
upload bytes per day.

Daily quotas are sliding 24-hour windows. A refusal is RESOURCE_EXHAUSTED, retryable,
with `retry_after_s`: when the window frees enough (or null where that depends on
other requests, e.g. a session closing). Submissions are restored from the job records on
start, upload bytes are counted since the server started. Without authentication every
client is the anonymous user None and shares one quota.

A submission (`submit` or `run_begin`) is checked and counted in one step
(`charge_submission`), before its job exists: `submit` waits for the validator, so requests
pipelined before any answer would otherwise all pass the check. The charge is then settled
(its job is queued and counts itself) or refunded (the checkpoint was refused).
"""
from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from datetime import datetime

from cw_client.shared.errors import InvalidArgument, ResourceExhausted

DAY_S = 24 * 3600.0


@dataclass(frozen=True)
class Quota:
    """None means no limit of its own (the server-wide limits still apply)."""

    sessions: int | None = None
    queued_jobs: int | None = None
    submissions_per_task_per_day: int | None = None
    upload_bytes_per_day: int | None = None

    @classmethod
    def from_table(cls, table: dict, base: Quota | None = None, where: str = "quotas") -> Quota:
        """A quota from a TOML table; keys it leaves out come from `base`."""
        known = {f.name for f in fields(cls)}
        unknown = set(table) - known
        if unknown:
            raise ValueError(f"[{where}] has unknown keys {sorted(unknown)}; known: {sorted(known)}")
        for key, value in table.items():
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"[{where}] {key} must be a non-negative int; got {value!r}")
        values = {f.name: getattr(base, f.name) if base else None for f in fields(cls)}
        return cls(**{**values, **table})


class Window:
    """Amounts recorded in the last 24 hours."""

    def __init__(self) -> None:
        self.events: deque[tuple[float, int]] = deque()
        self.total = 0

    def used(self, now: float) -> int:
        while self.events and self.events[0][0] <= now - DAY_S:
            self.total -= self.events.popleft()[1]
        return self.total

    def free_after(self, now: float, needed: int, limit: int) -> float:
        """Seconds until `needed` more fit under `limit`."""
        excess = self.used(now) + needed - limit
        for moment, amount in self.events:
            excess -= amount
            if excess <= 0:
                return max(0.0, moment + DAY_S - now)
        return DAY_S

    def add(self, moment: float, amount: int) -> None:
        self.events.append((moment, amount))
        self.total += amount

    def remove(self, moment: float, amount: int) -> None:
        """Take back an amount added at `moment` (nothing if it has left the window)."""
        try:
            self.events.remove((moment, amount))
        except ValueError:
            return
        self.total -= amount


@dataclass(frozen=True)
class Charge:
    """One submission counted against its user's quotas before its job exists."""

    user: str | None
    task: str
    moment: float


class Quotas:
    def __init__(self, default: Quota, per_user: dict[str, Quota], *, clock: Callable[[], float] = time.time) -> None:
        self.default, self.per_user, self.clock = default, per_user, clock
        self.windows: dict[tuple, Window] = {}
        self.held: Counter[str | None] = Counter()  # charged submissions whose jobs do not exist yet

    def of(self, user: str | None) -> Quota:
        return self.per_user.get(user, self.default) if user is not None else self.default

    def _window(self, *key) -> Window:
        return self.windows.setdefault(key, Window())

    def check_sessions(self, user: str | None, held: int, limit: int | None) -> None:
        if limit is not None and held >= limit:
            raise ResourceExhausted(f"user {user!r} holds {held} sessions, the most one user may; close one",
                                    retry_after_s=None)

    def check_jobs(self, user: str | None, unfinished: int) -> None:
        """`unfinished`: the user's queued and running jobs; charged submissions count too."""
        unfinished += self.held[user]
        limit = self.of(user).queued_jobs
        if limit is not None and unfinished >= limit:
            raise ResourceExhausted(f"user {user!r} has {unfinished} unfinished jobs, the most allowed; "
                                    "wait for one to finish or cancel one", retry_after_s=None)

    def check_submission(self, user: str | None, task: str) -> None:
        limit = self.of(user).submissions_per_task_per_day
        window, now = self._window("submit", user, task), self.clock()
        if limit is not None and window.used(now) + 1 > limit:
            raise ResourceExhausted(f"user {user!r} made {limit} submissions for {task} in the last 24 h, the most "
                                    "allowed", retry_after_s=window.free_after(now, 1, limit))

    def charge_submission(self, user: str | None, task: str, unfinished: int) -> Charge:
        """Check the job and daily submission quotas and count one more submission, at once."""
        self.check_jobs(user, unfinished)
        self.check_submission(user, task)
        charge = Charge(user, task, self.clock())
        self.record_submission(user, task, charge.moment)
        self.held[user] += 1
        return charge

    def settle(self, charge: Charge) -> None:
        """The charged submission's job exists now: the job queue counts it from here on."""
        self.held[charge.user] -= 1

    def refund(self, charge: Charge) -> None:
        """The charged submission made no job (refused, or the disk could not take it)."""
        self.settle(charge)
        self._window("submit", charge.user, charge.task).remove(charge.moment, 1)

    def record_submission(self, user: str | None, task: str, moment: float | None = None) -> None:
        self._window("submit", user, task).add(self.clock() if moment is None else moment, 1)

    def restore_submissions(self, jobs) -> None:
        """Count the submissions of the last day from the job records (`submitted` ISO times)."""
        for job in jobs:
            try:
                moment = datetime.fromisoformat(job.submitted).timestamp()
            except (TypeError, ValueError):
                continue
            if moment > self.clock() - DAY_S:
                self.record_submission(job.owner, job.task, moment)

    def check_upload(self, user: str | None, size: int) -> None:
        limit = self.of(user).upload_bytes_per_day
        window, now = self._window("upload", user), self.clock()
        if limit is not None and size > limit:
            raise InvalidArgument(f"an upload of {size} bytes exceeds the daily upload quota of {limit} bytes")
        if limit is not None and window.used(now) + size > limit:
            raise ResourceExhausted(f"user {user!r} uploaded {window.used(now)} bytes in the last 24 h; "
                                    f"{size} more exceed the {limit}-byte quota",
                                    retry_after_s=window.free_after(now, size, limit))

    def record_upload(self, user: str | None, size: int) -> None:
        self._window("upload", user).add(self.clock(), size)
