"""Session routing: which worker process plays which session, and what waits for it.

A session (a practice episode from `open`, or a scored run from `run_begin`) owns one
worker process (workers.py). Requests for it queue here and go to the worker one at a
time; the worker's answer completes the request in flight and the next one is sent.
Sessions are found by token and by worker in dicts, never by scanning. Spare workers are
started ahead, so an `open` does not wait for a Python interpreter to boot. Ending a
session retires its worker without blocking the loop (`reap` collects it later) and
answers whatever still waited for it.
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from cw_client.shared.errors import Internal, InvalidArgument, NotFound, ResourceExhausted
from cw_client.shared.protocol import pack, reply_error, reply_ok, unpack
from cw_server.service.access import Caller, may_see
from cw_server.service.intake import Route
from cw_server.service.limits import brief
from cw_server.service.replies import Entry
from cw_server.service.workers import Worker

Complete = Callable[[Entry, Route, bytes], None]  # answer a request (and its parked retries)
MAX_QUEUED = 16  # requests waiting for one session's worker; a client that pipelines more is refused


@dataclass
class Session:
    token: str
    worker: Worker
    info: dict  # the open (or run_begin) reply body, before the worker's part
    owner: str | None = None
    run: str | None = None  # the job id of a scored run; None for a practice session
    touched: float = field(default_factory=time.monotonic)
    t: int = 0
    done: bool = False
    run_finished: bool = False  # a scored run's last episode is over (its results are written)
    current: tuple | None = None  # (route, request, entry) the worker is handling
    queue: deque = field(default_factory=deque)  # (route, request, entry) waiting for the worker


class Sessions:
    """The live sessions, their workers and the spare workers."""

    def __init__(self, complete: Complete, *, spare_workers: int,
                 on_end: Callable[[Session, str | None], None],
                 on_run_finished: Callable[[Session], None]) -> None:
        self.complete, self.spare_workers = complete, spare_workers
        self.on_end, self.on_run_finished = on_end, on_run_finished
        self.by_token: dict[str, Session] = {}
        self.by_worker: dict[Worker, Session] = {}
        self.spares: list[Worker] = []
        self.retired: list[Worker] = []  # closed workers whose processes are still exiting
        self.stopping = False

    def __len__(self) -> int:
        return len(self.by_token)

    def lookup(self, token) -> Session | None:
        return self.by_token.get(token)

    def get(self, token, caller: Caller) -> Session:
        """The caller's session `token`: InvalidArgument without one, NotFound for an unknown
        session or another user's."""
        if token is None:
            raise InvalidArgument("this op needs the 'session' field of the envelope")
        session = self.by_token.get(token)
        if session is None or not may_see(caller, session.owner):
            raise NotFound(f"no session {brief(token)} (closed, expired or never opened)")
        return session

    def held_by(self, user: str | None) -> int:
        return sum(1 for s in self.by_token.values() if s.owner == user)

    def workers(self) -> list[Worker]:
        return list(self.by_worker) + self.spares

    def owns(self, worker: Worker) -> bool:
        return worker in self.by_worker or worker in self.spares

    def refill_spares(self) -> None:
        while not self.stopping and len(self.spares) < self.spare_workers:
            self.spares.append(Worker("session"))

    def start(self, token: str, info: dict, owner: str | None, first: tuple, run: str | None = None) -> Session:
        """A new session on a spare worker; `first` = (route, worker request, entry) opens it."""
        worker = self.spares.pop(0) if self.spares else Worker("session")
        self.refill_spares()
        session = Session(token, worker, info, owner=owner, run=run)
        self.by_token[token] = session
        self.by_worker[worker] = session
        self.forward(session, first)
        return session

    def forward(self, session: Session, item: tuple) -> None:
        """Queue (route, worker request, entry) for the session's worker: ResourceExhausted
        when MAX_QUEUED already wait (a client sending without reading its replies)."""
        if len(session.queue) >= MAX_QUEUED:
            raise ResourceExhausted(f"{MAX_QUEUED} requests already wait for session {session.token}; "
                                    "read their replies first")
        session.touched = time.monotonic()
        session.queue.append(item)
        self._pump(session)

    def _pump(self, session: Session) -> None:
        if session.current is not None or not session.queue:
            return
        session.current = session.queue.popleft()
        try:
            session.worker.send(session.current[1])
        except (OSError, ValueError):
            self.worker_died(session.worker)

    def on_worker(self, worker: Worker) -> None:
        """The worker wrote to its pipe: a reply for its session, its ready notice, or EOF."""
        received = worker.receive()
        if received is None:
            self.worker_died(worker)
            return
        header, frame = received
        session = self.by_worker.get(worker)
        if header.get("ready") or session is None or session.current is None:
            return
        (route, inner, entry), session.current = session.current, None
        session.touched = time.monotonic()  # the lease runs from the reply: a slow open is not idle time
        if inner["op"] in ("open", "run_begin"):
            if not header.get("ok"):
                self.complete(entry, route, frame)
                self.end(session)
                return
            frame = pack(reply_ok(inner["id"], {**session.info, **unpack(frame)["body"]}))
        self.complete(entry, route, frame)
        if header.get("ok"):
            session.t = header.get("t", session.t)
            session.done = header.get("done", session.done)
            if header.get("run_finished") and not session.run_finished:
                session.run_finished = True
                self.on_run_finished(session)
        if header.get("closed"):
            self.end(session)
        else:
            self._pump(session)

    def worker_died(self, worker: Worker) -> None:
        if worker in self.spares:
            self.spares.remove(worker)
            self.refill_spares()
            return
        session = self.by_worker.get(worker)
        if session is None:
            return
        pending = ([session.current] if session.current else []) + list(session.queue)
        session.current = None
        session.queue.clear()
        for route, inner, entry in pending:
            error = Internal(f"the simulation worker of session {session.token} died; the session is closed")
            self.complete(entry, route, pack(reply_error(inner["id"], error.to_wire())))
        self.end(session, "worker_died")

    def end(self, session: Session, reason: str | None = None) -> None:
        """Forget the session, retire its worker and answer whatever still waited for it."""
        if self.by_token.pop(session.token, None) is None:
            return
        self.by_worker.pop(session.worker, None)
        session.worker.retire()
        self.retired.append(session.worker)
        self.on_end(session, reason)
        for route, inner, entry in session.queue:
            closed = NotFound(f"session {session.token} closed")
            self.complete(entry, route, pack(reply_error(inner["id"], closed.to_wire())))
        session.queue.clear()

    def reap(self, idle_timeout_s: float) -> list[Session]:
        """End sessions idle for longer than `idle_timeout_s`; collect exited workers."""
        cutoff = time.monotonic() - idle_timeout_s
        expired = [s for s in self.by_token.values() if s.touched < cutoff and s.current is None]
        for session in expired:
            self.end(session, "expired")
        self.retired = [w for w in self.retired if not w.finished()]
        return expired

    def shutdown(self) -> None:
        self.stopping = True
        for session in list(self.by_token.values()):
            self.end(session)
        for worker in self.spares + self.retired:
            worker.stop(timeout_s=0.5)
        self.spares.clear()
