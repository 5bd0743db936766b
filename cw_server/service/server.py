"""The evaluation server: one ROUTER socket, a poll loop, work in worker processes.

This module assembles the server from its parts and runs the loop; each part has one job:

- intake.py: ROUTER frames -> a checked request, or the error reply that answers them
  (bounded decoding work per frame, whatever a client sends);
- routing.py: the reply cache first (replies.py: retries are safe), then the op table
  (ops.py: each op's fields and handler), one answer per request;
- outbox.py: every reply leaves through it, cached and audited (audit.py) first, within
  what one connection may leave unread;
- info_ops.py: hello, ping and the task catalogue (catalogue.py), inline;
- session_ops.py: open, run_begin, reset, step, close; each session is played by its own
  worker process (sessions.py, workers.py);
- upload_ops.py: chunked uploads (uploads.py) within the caller's quota (quotas.py);
- job_ops.py: submit (validator processes, submissions.py and validators.py) and the job
  ops (jobs.py).

The loop never simulates. Under CURVE (auth.py) every request carries its user; objects
belong to users (access.py) and job sizes are capped (limits.py). The settings are
validated before the server starts (config.py). SIGINT/SIGTERM stop the loop cleanly:
workers are stopped, running jobs stay resumable. Jobs on Ray with no cluster named play on
one local Ray instance the server starts with itself and stops last (ray_head.py).
"""
from __future__ import annotations

import logging
import signal
import time
from pathlib import Path

import zmq

from cw_client.shared.protocol import MAX_MESSAGE_BYTES, PROTOCOL_VERSION
from cw_server.eval.store import ResultStore
from cw_server.service import intake, ray_head
from cw_server.service.audit import AuditLog
from cw_server.service.auth import enable_curve
from cw_server.service.catalogue import Catalogue
from cw_server.service.config import ServerConfig
from cw_server.service.info_ops import InfoOps
from cw_server.service.job_ops import JobOps
from cw_server.service.jobs import JobQueue
from cw_server.service.ops import Op
from cw_server.service.outbox import Outbox
from cw_server.service.quotas import Quotas
from cw_server.service.replies import ReplyCache
from cw_server.service.routing import Router
from cw_server.service.session_ops import SessionOps
from cw_server.service.state_doctor import examine
from cw_server.service.upload_ops import UploadOps
from cw_server.service.uploads import UploadStore
from cw_server.service.workers import Worker

__all__ = ["Server", "ServerConfig"]

log = logging.getLogger("cw_server.service")

BURST = 64  # requests read per wake-up before the workers get their turn


class Server:
    """The parts, wired together on one bound socket; `serve_forever` runs them."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        # Runs and jobs are scored on `catalogue` (the benchmark_dir split); practice sessions
        # always play the public dev split, so a private test split is never practised on.
        self.practice = Catalogue()
        self.catalogue = Catalogue(config.benchmark_dir) if config.benchmark_dir is not None else self.practice
        self.catalogue.specs  # noqa: B018 - build the task table before the first client waits for it
        state = Path(config.state_dir)
        self.replies = ReplyCache(max_bytes=config.reply_cache_bytes, client_bytes=config.reply_cache_client_bytes,
                                  idle_s=config.idle_timeout_s)
        self.uploads = UploadStore(state / "uploads", max_bytes=config.max_upload_bytes,
                                   chunk_bytes=config.upload_chunk_bytes, max_uploads=config.max_uploads,
                                   user_uploads=config.user_upload_limit())
        examine(state)  # damaged state moved aside (logged, REPORT.json) and rebuilt where it can be, before it is read
        self.store = ResultStore.in_state_dir(state)
        # backend ray without an address: one local Ray instance for the server's lifetime, not one per job
        self.ray_head = ray_head.for_server(config.backend, config.ray_address)
        self.jobs = JobQueue(state / "jobs", self.store, parallel=config.job_parallel, retries=config.job_retries,
                             backend=config.backend,
                             ray_address=self.ray_head.address if self.ray_head is not None else config.ray_address)
        self.quotas = Quotas(config.quotas, config.user_quotas)
        self.quotas.restore_submissions(self.jobs.jobs.values())
        self.audit = AuditLog(state / "audit.jsonl", max_bytes=config.audit_max_bytes, backups=config.log_backups)
        self.stopping = False
        self.housekeeping_due = 0.0
        self.context = zmq.Context()
        self.socket = self._bind()
        self._polled: tuple[Worker, ...] | None = None  # the workers `_poll` was built for
        self._poll: tuple[zmq.Poller, dict[int, Worker]] = (zmq.Poller(), {})
        self.outbox = Outbox(self.socket, self.replies, self.audit, max_unread=config.max_unread_reply_bytes)
        self.session_ops = SessionOps(config, practice=self.practice, scored=self.catalogue, jobs=self.jobs,
                                      quotas=self.quotas, audit=self.audit, replies=self.replies, outbox=self.outbox)
        self.sessions = self.session_ops.sessions
        self.job_ops = JobOps(config, scored=self.catalogue, uploads=self.uploads, jobs=self.jobs,
                              quotas=self.quotas, outbox=self.outbox)
        self.validators = self.job_ops.submissions.validators
        self.router = Router(self.outbox, self.replies, self.sessions, stopping=lambda: self.stopping)
        info = InfoOps(config, self.catalogue, self.quotas, self.sessions, self.router,
                       authenticated=self.authenticator is not None)
        for group in (info, self.session_ops, UploadOps(self.uploads, self.quotas), self.job_ops):
            self.router.install(group.ops())

    def _bind(self) -> zmq.Socket:
        """The ROUTER socket, under CURVE when auth_dir is set, bound to the configured address."""
        socket = self.context.socket(zmq.ROUTER)
        socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        socket.setsockopt(zmq.LINGER, 1000)
        socket.setsockopt(zmq.ROUTER_MANDATORY, 0)
        auth_dir = self.config.auth_dir
        # Without authentication a client reconnecting with its routing id takes it over; under
        # CURVE no connection is taken over, since another user can choose the same id (outbox.py)
        socket.setsockopt(zmq.ROUTER_HANDOVER, int(auth_dir is None))
        self.authenticator = enable_curve(self.context, socket, auth_dir) if auth_dir is not None else None
        socket.bind(self.config.bind)
        return socket

    @property
    def op_table(self) -> dict[str, Op]:
        """Every op the server implements (docs/protocol.md section 5), one entry each."""
        return self.router.table

    # --- the loop ------------------------------------------------------------------------

    def serve_forever(self) -> None:
        """Serve until SIGINT or SIGTERM, then shut down."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._request_stop)
        self.sessions.refill_spares()
        self.validators.start()
        log.info("serving protocol %s on %s", PROTOCOL_VERSION, self.config.bind)
        try:
            while not self.stopping:
                self._poll_once()
        finally:
            self.shutdown()

    def _request_stop(self, *_: object) -> None:
        self.stopping = True

    def _workers(self) -> list[Worker]:
        return self.sessions.workers() + self.validators.workers()

    def _poller(self) -> tuple[zmq.Poller, dict[int, Worker]]:
        """The poller of the socket and every worker's pipe, built again only when the workers
        changed (a session opened or ended, a validator replaced), not on every wake-up."""
        workers = tuple(self._workers())
        if workers != self._polled:
            poller = zmq.Poller()
            poller.register(self.socket, zmq.POLLIN)
            by_fd = {}
            for worker in workers:
                by_fd[worker.fileno()] = worker
                poller.register(worker.fileno(), zmq.POLLIN)
            self._polled, self._poll = workers, (poller, by_fd)
        return self._poll

    def _poll_once(self) -> None:
        poller, by_fd = self._poller()
        try:
            events = dict(poller.poll(self.config.poll_ms))
        except zmq.ZMQError:
            return  # interrupted by a signal: the loop condition decides
        for fd, worker in by_fd.items():
            if fd in events:
                try:
                    self._on_worker(worker)
                except Exception:  # a server bug must cost at most that worker's request, never the loop
                    log.exception("handling a worker's message failed")
        if self.socket in events:
            self._drain_socket()
        now = time.monotonic()
        if now >= self.housekeeping_due:  # leases, uploads, job processes: a few times a second,
            self.housekeeping_due = now + self.config.poll_ms / 1000  # not on every step's wake-up
            for chore in (self._reap, self.validators.tick, self.jobs.tick):
                try:
                    chore()
                except Exception:  # a full disk or a bug: housekeeping runs again next time, the loop goes on
                    log.exception("housekeeping (%s) failed", chore.__name__)

    def _drain_socket(self) -> None:
        """Answer a burst of requests without starving the workers."""
        authenticated = self.authenticator is not None  # frames then carry the ZAP User-Id
        for _ in range(BURST):
            try:
                frames = self.socket.recv_multipart(zmq.NOBLOCK, copy=not authenticated)
            except zmq.Again:
                break
            try:
                route, caller, request = intake.receive(frames, self.config.admins)
                self.outbox.arrived(route)
                if isinstance(request, bytes):  # the frames were no request: this is their error reply
                    self.outbox.send(route, request)
                else:
                    self.router.dispatch(route, request, caller)
            except Exception:  # a server bug must cost at most that request, never the loop
                log.exception("handling a request failed")

    def _on_worker(self, worker: Worker) -> None:
        if self.validators.owns(worker):
            self.validators.on_worker(worker)
        elif self.sessions.owns(worker):
            self.sessions.on_worker(worker)

    def _reap(self) -> None:
        for session in self.sessions.reap(self.config.idle_timeout_s):
            log.info("session %s expired", session.token)
        self.uploads.reap(self.config.idle_timeout_s)
        self.outbox.tidy()

    # --- shutdown ------------------------------------------------------------------------

    def shutdown(self) -> None:
        """Stop the workers and the validator, close the stores and the socket; running jobs
        stay resumable."""
        log.info("shutting down: %d sessions, %d running jobs", len(self.sessions), len(self.jobs.running))
        self.stopping = True
        self.sessions.shutdown()
        self.validators.stop()
        self.jobs.stop()
        if self.ray_head is not None:  # after the jobs: none of them is left to lose its cluster
            self.ray_head.stop()
        self.audit.close()
        self.store.close()
        self.socket.close()
        if self.authenticator is not None:
            self.authenticator.stop()
        self.context.term()
