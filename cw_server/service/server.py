"""The evaluation server: one ROUTER socket, a poll loop, work in worker processes.

The loop never simulates. Cheap ops (hello, catalogue, jobs, uploads) are answered
inline; session ops go to the session's own worker process, checkpoint validation to a
validator process, evaluations to job processes (jobs.py). Every request gets exactly one
reply; anything a client sends, however broken, ends as a typed error reply and never
as an exception in the loop (intake.py bounds the decoding work per frame). Replies are
cached by request id per client (replies.py), so retries are safe. Under CURVE (auth.py)
every request carries its user; objects belong to users (access.py), quotas (quotas.py)
and job sizes (limits.py) are enforced here, and state changes are audited (audit.py).
SIGINT/SIGTERM stop the loop cleanly: workers are stopped, running jobs stay resumable.
"""
from __future__ import annotations

import logging
import secrets
import signal
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import zmq

from cw_client import __version__
from cw_client.errors import (
    FailedPrecondition,
    Internal,
    InvalidArgument,
    NotFound,
    ProtocolError,
    ResourceExhausted,
    Unavailable,
    Unimplemented,
)
from cw_client.protocol import (
    MAX_MESSAGE_BYTES,
    MAX_NESTING,
    MAX_REQUEST_ELEMENTS,
    PROTOCOL_MAJOR,
    PROTOCOL_VERSION,
    pack,
    reply_error,
    reply_ok,
    unpack,
)
from cw_server.service import intake
from cw_server.service.access import Caller, may_see, object_id
from cw_server.service.audit import AUDITED, AuditLog
from cw_server.service.auth import enable_curve, is_loopback
from cw_server.service.catalogue import Catalogue, check_modalities, observation_spec
from cw_server.service.config import ServerConfig
from cw_server.service.intake import Route
from cw_server.service.jobs import JobQueue
from cw_server.service.limits import brief, is_int
from cw_server.service.quotas import Quotas
from cw_server.service.replies import Entry, ReplyCache, fingerprint
from cw_server.service.submissions import Submissions
from cw_server.service.uploads import UploadStore
from cw_server.service.workers import Worker

__all__ = ["Server", "ServerConfig"]

log = logging.getLogger("cw_server.service")

SESSION_OPS = ("reset", "step", "close")
ZERO_COPY_BYTES = 64 * 1024  # replies this large (observations) go to ZeroMQ without a copy
# The body fields each op accepts (docs/protocol.md section 5); anything else is refused,
# so a misspelt option never silently falls back to a default.
BODY_FIELDS = {
    "hello": {"client", "protocol"}, "list_tasks": set(), "task_spec": {"task", "modalities"},
    "benchmark_info": set(), "ping": set(), "open": {"task", "offset", "pair", "modalities", "seed"},
    "reset": set(), "step": {"action"}, "close": set(), "upload_begin": {"size", "sha256"},
    "upload_chunk": {"upload", "offset", "data"}, "upload_abort": {"upload"},
    "submit": {"upload", "task", "pairs_per_offset", "offsets", "seeds", "name", "rollout_precision"},
    "job_status": {"job"}, "job_result": {"job"}, "cancel": {"job"}, "results": set(),
    "publish": {"job"}, "unpublish": {"job"},
}
REQUIRED_FIELDS = {"step": {"action"}}
MAX_CLIENT_NAME = 100


class InsecureBind(ValueError):
    """A non-loopback address without authentication (and without --insecure)."""


@dataclass
class Session:
    token: str
    worker: Worker
    info: dict  # the open reply body
    owner: str | None = None
    touched: float = field(default_factory=time.monotonic)
    t: int = 0
    done: bool = False
    current: tuple | None = None  # (route, request, entry) the worker is handling
    queue: deque = field(default_factory=deque)  # (route, request, entry) waiting for the worker


class Server:
    def __init__(self, config: ServerConfig) -> None:
        if config.auth_dir is None and not config.insecure and not is_loopback(config.bind):
            raise InsecureBind(f"refusing to bind {config.bind} without authentication: anyone who can reach it "
                               "could use this server; pass --auth DIR (CURVE keys) or, on a trusted network, "
                               "--insecure")
        self.config = config
        self.catalogue = Catalogue()
        self.catalogue.specs  # noqa: B018 - build the task table before the first client waits for it
        self.replies = ReplyCache(max_bytes=config.reply_cache_bytes)
        state = Path(config.state_dir)
        self.uploads = UploadStore(state / "uploads", max_bytes=config.max_upload_bytes,
                                   chunk_bytes=config.upload_chunk_bytes)
        self.jobs = JobQueue(state / "jobs", parallel=config.job_parallel, retries=config.job_retries,
                             backend=config.backend, ray_address=config.ray_address)
        self.quotas = Quotas(config.quota, config.user_quotas)
        self.quotas.restore_submissions(self.jobs.jobs.values())
        self.audit = AuditLog(state / "audit.jsonl")
        self.sessions: dict[str, Session] = {}
        self.spares: list[Worker] = []
        self.submissions = Submissions(self.catalogue, self.uploads, self.jobs, job_threads=config.job_threads,
                                       limits=config.limits, quotas=self.quotas, complete=self._complete)
        self.retired: list[Worker] = []  # closed workers whose processes are still exiting
        self.stopping = False
        self.housekeeping_due = 0.0
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self.socket.setsockopt(zmq.LINGER, 1000)
        self.socket.setsockopt(zmq.ROUTER_MANDATORY, 0)
        self.socket.setsockopt(zmq.ROUTER_HANDOVER, 1)  # a client reconnecting with its routing id takes it over
        self.authenticator = enable_curve(self.context, self.socket, config.auth_dir) if config.auth_dir else None
        self.socket.bind(config.bind)
        self.handlers = {
            "hello": self.op_hello, "list_tasks": lambda r, c: self.catalogue.list_tasks(),
            "task_spec": lambda r, c: self.catalogue.task_spec(r["body"]),
            "benchmark_info": lambda r, c: self.catalogue.benchmark_info(), "ping": self.op_ping,
            "upload_begin": self.op_upload_begin,
            "upload_chunk": lambda r, c: self.uploads.chunk(object_id(r["body"], "upload"), r["body"], c),
            "upload_abort": lambda r, c: self.uploads.abort(object_id(r["body"], "upload"), c),
            "job_status": lambda r, c: self.jobs.status(object_id(r["body"], "job"), c),
            "job_result": lambda r, c: self.jobs.result(object_id(r["body"], "job"), c),
            "cancel": lambda r, c: self.jobs.cancel(object_id(r["body"], "job"), c),
            "results": lambda r, c: self.jobs.results(c),
            "publish": lambda r, c: self.jobs.publish(object_id(r["body"], "job"), c, True),
            "unpublish": lambda r, c: self.jobs.publish(object_id(r["body"], "job"), c, False),
        }
        self.deferred = {"open": self.op_open, "submit": self.submissions.submit,
                         **{op: self.op_session for op in SESSION_OPS}}
        if set(self.handlers) | set(self.deferred) != set(BODY_FIELDS):
            raise RuntimeError("every op in BODY_FIELDS needs exactly one handler")

    # --- the loop ------------------------------------------------------------------------

    def serve_forever(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._request_stop)
        self._refill_spares()
        self.submissions.start()
        log.info("serving protocol %s on %s", PROTOCOL_VERSION, self.config.bind)
        try:
            while not self.stopping:
                self._poll_once()
        finally:
            self.shutdown()

    def _request_stop(self, *_) -> None:
        self.stopping = True

    def _workers(self) -> list[Worker]:
        validator = self.submissions.validator
        return [s.worker for s in self.sessions.values()] + self.spares + ([validator] if validator else [])

    def _poll_once(self) -> None:
        poller = zmq.Poller()
        poller.register(self.socket, zmq.POLLIN)
        by_fd = {}
        for worker in self._workers():
            by_fd[worker.fileno()] = worker
            poller.register(worker.fileno(), zmq.POLLIN)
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
            authenticated = self.authenticator is not None  # frames then carry the ZAP User-Id
            for _ in range(64):  # drain a burst without starving the workers
                try:
                    frames = self.socket.recv_multipart(zmq.NOBLOCK, copy=not authenticated)
                except zmq.Again:
                    break
                try:
                    self._on_frames(frames)
                except Exception:  # a server bug must cost at most that request, never the loop
                    log.exception("handling a request failed")
        now = time.monotonic()
        if now >= self.housekeeping_due:  # leases, uploads, job processes: a few times a second,
            self.housekeeping_due = now + self.config.poll_ms / 1000  # not on every step's wake-up
            self._reap()
            self.jobs.tick()

    # --- requests ------------------------------------------------------------------------

    def _send(self, route: Route, frame: bytes) -> None:
        try:
            parts = [route.identity, b"", frame] if route.delimited else [route.identity, frame]
            self.socket.send_multipart(parts, zmq.NOBLOCK, copy=len(frame) < ZERO_COPY_BYTES)
        except zmq.ZMQError as error:  # the peer is gone; its reply stays cached for a retry
            log.info("reply not delivered: %s", error)

    def _on_frames(self, frames: list) -> None:
        route, payload, user = intake.split(frames)
        caller = intake.caller_of(route, user, self.config.admins)
        request_id = None
        try:
            message = intake.read(payload)
            request_id = intake.request_id_of(message)
            request = intake.checked(message)
        except ProtocolError as error:
            self._send(route, pack(reply_error(request_id, error.to_wire())))
            return
        except Exception as error:  # whatever a frame does, the loop survives it
            log.exception("undecodable request")
            problem = InvalidArgument(f"undecodable request: {type(error).__name__}")
            self._send(route, pack(reply_error(request_id, problem.to_wire())))
            return
        self._dispatch(route, request, caller)

    def _dispatch(self, route: Route, request: dict, caller: Caller) -> None:
        token = request["session"]
        session = self.sessions.get(token) if token is not None else None
        if session is not None and not may_see(caller, session.owner):
            session = None  # another user's session: answered as an unknown one
        key = token if token is not None else caller.cache_table
        ended, owner = self.replies.owner(key) if token is not None and session is None else (False, None)
        readable = token is None or session is not None or (ended and may_see(caller, owner))
        try:
            digest = fingerprint(request["op"], request["body"])
            entry = self.replies.lookup(key, request["id"], digest) if readable else None
        except ProtocolError as error:
            self._send(route, pack(reply_error(request["id"], error.to_wire())))
            return
        if entry is not None:  # a retry: the first answer, now or when it is known
            if entry.frame is not None:
                self._send(route, entry.frame)
            else:
                entry.waiters.append(route)
            return
        if self.stopping:
            self._send(route, pack(reply_error(request["id"], Unavailable("the server is shutting down").to_wire())))
            return
        if token is None or session is not None:
            entry = self.replies.begin(key, request["id"], digest, session=token is not None, owner=caller.user)
        else:  # an unknown session: answer, but keep no table for a token anyone can invent
            entry = Entry(digest)
        op = request["op"]
        if op in AUDITED:
            entry.audit = (caller.user, op, request)
        try:
            if op not in BODY_FIELDS:
                raise Unimplemented(f"unknown op {brief(op)}; this server implements {self.ops}")
            _check_fields(op, request["body"])
            if op in self.deferred:
                self.deferred[op](route, request, entry, caller)
                return
            body = self.handlers[op](request, caller)
            self._complete(entry, route, pack(reply_ok(request["id"], body)))
        except ProtocolError as error:
            self._complete(entry, route, pack(reply_error(request["id"], error.to_wire())))
        except Exception as error:  # a server bug must not kill the server
            log.exception("op %s failed", op)
            problem = Internal(f"{type(error).__name__}: {error}")
            self._complete(entry, route, pack(reply_error(request["id"], problem.to_wire())))

    def _complete(self, entry: Entry, route: Route, frame: bytes) -> None:
        self.replies.store(entry, frame)
        if entry.audit is not None:
            user, op, request = entry.audit
            entry.audit = None
            self.audit.reply(user, op, request, frame)
        self._send(route, frame)
        for waiter in entry.waiters:
            self._send(waiter, frame)
        entry.waiters.clear()

    @property
    def ops(self) -> list[str]:
        return sorted(BODY_FIELDS)

    # --- inline ops ----------------------------------------------------------------------

    def op_hello(self, request: dict, caller: Caller) -> dict:
        asked = request["body"].get("protocol", PROTOCOL_VERSION)
        if not isinstance(asked, str):
            raise InvalidArgument("protocol must be a version string such as '1.0'")
        client = request["body"].get("client", "")
        if not isinstance(client, str) or len(client) > MAX_CLIENT_NAME:
            raise InvalidArgument(f"client must be a string of at most {MAX_CLIENT_NAME} characters; "
                                  f"got {brief(client)}")
        major = asked.split(".")[0]
        if major != str(PROTOCOL_MAJOR):
            raise FailedPrecondition(f"protocol {brief(asked)} is not supported; this server speaks {PROTOCOL_VERSION}")
        c = self.config
        quota = self.quotas.of(caller.user)
        return {"server": "contactworld-pybullet", "server_version": __version__, "protocol": PROTOCOL_VERSION,
                "benchmark": self.catalogue.benchmark_version, "ops": self.ops,
                "user": caller.user, "admin": caller.admin, "authenticated": self.authenticator is not None,
                "limits": {"max_message_bytes": MAX_MESSAGE_BYTES, "upload_chunk_bytes": c.upload_chunk_bytes,
                           "max_upload_bytes": c.max_upload_bytes, "max_sessions": c.max_sessions,
                           "idle_timeout_s": c.idle_timeout_s, "max_request_elements": MAX_REQUEST_ELEMENTS,
                           "max_nesting": MAX_NESTING, **c.limits.to_wire()},
                "quota": {"sessions": c.session_limit(caller.user), "queued_jobs": quota.queued_jobs,
                          "submissions_per_task_per_day": quota.submissions_per_task_per_day,
                          "upload_bytes_per_day": quota.upload_bytes_per_day}}

    def op_ping(self, request: dict, caller: Caller) -> dict:
        body: dict = {"time": time.time()}
        if request["session"] is not None:
            session = self._session(request["session"], caller)
            session.touched = time.monotonic()
            body["session"] = {"t": session.t, "done": session.done, "idle_timeout_s": self.config.idle_timeout_s}
        return body

    def op_upload_begin(self, request: dict, caller: Caller) -> dict:
        size = request["body"].get("size")
        if is_int(size) and 0 < size <= self.config.max_upload_bytes:
            self.quotas.check_upload(caller.user, size)
        reply = self.uploads.begin(request["body"], caller)
        self.quotas.record_upload(caller.user, size)
        return reply

    # --- sessions ------------------------------------------------------------------------

    def _session(self, token, caller: Caller) -> Session:
        if token is None:
            raise InvalidArgument("this op needs the 'session' field of the envelope")
        session = self.sessions.get(token)
        if session is None or not may_see(caller, session.owner):
            raise NotFound(f"no session {brief(token)} (closed, expired or never opened)")
        return session

    def _refill_spares(self) -> None:
        while not self.stopping and len(self.spares) < self.config.spare_workers:
            self.spares.append(Worker("session"))

    def op_open(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        body = request["body"]
        task = self.catalogue.task(body.get("task"))
        offset, pair = self.catalogue.pair(task, body.get("offset"), body.get("pair"))
        modalities = check_modalities(body.get("modalities"))
        seed = body.get("seed", 0)
        if not is_int(seed) or not 0 <= seed < 2**32:
            raise InvalidArgument(f"seed must be an int in [0, 2**32); got {brief(seed)}")
        held = sum(1 for s in self.sessions.values() if s.owner == caller.user)
        self.quotas.check_sessions(caller.user, held, self.config.session_limit(caller.user))
        if len(self.sessions) >= self.config.max_sessions:
            raise ResourceExhausted(f"all {self.config.max_sessions} sessions are in use; close one or retry later")
        worker = self.spares.pop(0) if self.spares else Worker("session")
        self._refill_spares()
        token = f"s-{secrets.token_hex(12)}"
        info = {"session": token, "task": task, "offset": offset, "pair": pair, "modalities": list(modalities),
                "action": self.catalogue.action_spec(task), "observation": observation_spec(modalities),
                "idle_timeout_s": self.config.idle_timeout_s, "seed": seed}
        session = Session(token, worker, info, owner=caller.user)
        self.sessions[token] = session
        inner = {"id": request["id"], "op": "open", "body": {"task": task, "offset": offset, "pair": pair,
                                                              "modalities": list(modalities), "seed": seed}}
        self._forward(session, (route, inner, entry))

    def op_session(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        session = self._session(request["session"], caller)
        session.touched = time.monotonic()
        body = request["body"]
        self._forward(session, (route, {"id": request["id"], "op": request["op"], "body": body}, entry))

    def _forward(self, session: Session, item: tuple) -> None:
        session.queue.append(item)
        self._pump(session)

    def _pump(self, session: Session) -> None:
        if session.current is not None or not session.queue:
            return
        session.current = session.queue.popleft()
        try:
            session.worker.send(session.current[1])
        except (OSError, ValueError):
            self._worker_died(session.worker)

    def _on_worker(self, worker: Worker) -> None:
        if worker is self.submissions.validator:
            self.submissions.on_validator()
            return
        received = worker.receive()
        if received is None:
            self._worker_died(worker)
            return
        header, frame = received
        if header.get("ready"):
            return
        session = next(s for s in self.sessions.values() if s.worker is worker)
        (route, inner, entry), session.current = session.current, None
        session.touched = time.monotonic()  # the lease runs from the reply: a slow open is not idle time
        if inner["op"] == "open":
            if header.get("ok"):
                self._complete(entry, route, pack(reply_ok(inner["id"], {**session.info, **unpack(frame)["body"]})))
            else:
                self._complete(entry, route, frame)
                self._end_session(session)
                return
        else:
            self._complete(entry, route, frame)
        if header.get("ok"):
            session.t = header.get("t", session.t)
            session.done = header.get("done", session.done)
        if header.get("closed"):
            self._end_session(session)
        else:
            self._pump(session)

    def _worker_died(self, worker: Worker) -> None:
        if worker in self.spares:
            self.spares.remove(worker)
            self._refill_spares()
            return
        session = next((s for s in self.sessions.values() if s.worker is worker), None)
        if session is None:
            return
        pending = ([session.current] if session.current else []) + list(session.queue)
        session.current = None
        session.queue.clear()
        for route, inner, entry in pending:
            error = Internal(f"the simulation worker of session {session.token} died; the session is closed")
            self._complete(entry, route, pack(reply_error(inner["id"], error.to_wire())))
        self._end_session(session, "worker_died")

    def _end_session(self, session: Session, reason: str | None = None) -> None:
        if reason is not None:
            self.audit.record(session.owner, "session_end", reason, session=session.token)
        self.sessions.pop(session.token, None)
        self.replies.retire_session(session.token)
        session.worker.retire()
        self.retired.append(session.worker)
        for route, inner, entry in session.queue:
            closed = NotFound(f"session {session.token} closed")
            self._complete(entry, route, pack(reply_error(inner["id"], closed.to_wire())))
        session.queue.clear()

    def _reap(self) -> None:
        cutoff = time.monotonic() - self.config.idle_timeout_s
        for session in [s for s in self.sessions.values() if s.touched < cutoff and s.current is None]:
            log.info("session %s expired", session.token)
            self._end_session(session, "expired")
        self.uploads.reap(self.config.idle_timeout_s)
        self.retired = [w for w in self.retired if not w.finished()]

    # --- shutdown ------------------------------------------------------------------------

    def shutdown(self) -> None:
        log.info("shutting down: %d sessions, %d running jobs", len(self.sessions), len(self.jobs.running))
        self.stopping = True
        for session in list(self.sessions.values()):
            self._end_session(session)
        for worker in self.spares + self.retired:
            worker.stop(timeout_s=0.5)
        self.spares.clear()
        self.submissions.stop()
        self.jobs.stop()
        self.audit.close()
        self.socket.close()
        if self.authenticator is not None:
            self.authenticator.stop()
        self.context.term()


def _check_fields(op: str, body: dict) -> None:
    unknown = set(body) - BODY_FIELDS[op]
    if unknown:
        raise InvalidArgument(f"{op} does not take {sorted(unknown)}; its fields are {sorted(BODY_FIELDS[op])}")
    missing = REQUIRED_FIELDS.get(op, set()) - set(body)
    if missing:
        raise InvalidArgument(f"{op} needs {sorted(missing)}")
