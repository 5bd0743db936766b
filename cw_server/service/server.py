"""The evaluation server: one ROUTER socket, a poll loop, work in worker processes.

The loop never simulates. Cheap ops (hello, catalogue, jobs, uploads) are answered
inline; session ops go to the session's own worker process, checkpoint validation to a
validator process, evaluations to job processes (jobs.py). Every request gets exactly one
reply; anything a client sends, however broken, ends as a typed error reply and never
as an exception in the loop. Replies are cached by request id (replies.py), so retries
are safe. SIGINT/SIGTERM stop the loop cleanly: workers are stopped, running jobs stay
resumable on disk.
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
from cw_client.errors import (FailedPrecondition, Internal, InvalidArgument, NotFound, ProtocolError,
                              ResourceExhausted, Unavailable, Unimplemented)
from cw_client.protocol import (MAX_MESSAGE_BYTES, PROTOCOL_MAJOR, PROTOCOL_VERSION, check_request, decode_values,
                                pack, reply_error, reply_ok, unpack, unpack_frame)
from cw_server.service.catalogue import Catalogue, check_modalities, observation_spec
from cw_server.service.jobs import JobQueue
from cw_server.service.replies import Entry, ReplyCache, fingerprint
from cw_server.service.submissions import Submissions
from cw_server.service.uploads import UploadStore
from cw_server.service.workers import Worker

log = logging.getLogger("cw_server.service")

SESSION_OPS = ("reset", "step", "close")
ZERO_COPY_BYTES = 64 * 1024  # replies this large (observations) go to ZeroMQ without a copy
# The body fields each op accepts (docs/protocol.md section 5); anything else is refused,
# so a misspelt option never silently falls back to a default.
BODY_FIELDS = {
    "hello": {"client", "protocol"}, "list_tasks": set(), "task_spec": {"task", "modalities"},
    "benchmark_info": set(), "ping": set(), "open": {"task", "offset", "pair", "modalities", "seed"},
    "reset": set(), "step": {"action"}, "close": set(), "upload_begin": {"size", "sha256"},
    "upload_chunk": {"upload", "offset", "data"},
    "submit": {"upload", "task", "pairs_per_offset", "offsets", "seeds", "name", "rollout_precision"},
    "job_status": {"job"}, "job_result": {"job"}, "cancel": {"job"}, "results": set(),
}
REQUIRED_FIELDS = {"step": {"action"}}


@dataclass(frozen=True)
class ServerConfig:
    bind: str = "tcp://127.0.0.1:5555"
    state_dir: Path = Path("cw_state")
    max_sessions: int = 16
    idle_timeout_s: float = 600.0
    spare_workers: int = 1  # session workers started ahead, so `open` skips the imports
    job_parallel: int = 1
    job_threads: int = 2
    max_upload_bytes: int = 256 * 1024 * 1024
    upload_chunk_bytes: int = 1024 * 1024
    poll_ms: int = 200


@dataclass
class Session:
    token: str
    worker: Worker
    info: dict  # the open reply body
    touched: float = field(default_factory=time.monotonic)
    t: int = 0
    done: bool = False
    current: tuple | None = None  # (route, request, entry) the worker is handling
    queue: deque = field(default_factory=deque)  # (route, request, entry) waiting for the worker


class Server:
    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        self.catalogue = Catalogue()
        self.catalogue.specs  # noqa: B018 - build the task table before the first client waits for it
        self.replies = ReplyCache()
        state = Path(config.state_dir)
        self.uploads = UploadStore(state / "uploads", max_bytes=config.max_upload_bytes,
                                   chunk_bytes=config.upload_chunk_bytes)
        self.jobs = JobQueue(state / "jobs", parallel=config.job_parallel)
        self.sessions: dict[str, Session] = {}
        self.spares: list[Worker] = []
        self.submissions = Submissions(self.catalogue, self.uploads, self.jobs, job_threads=config.job_threads,
                                       complete=self._complete)
        self.retired: list[Worker] = []  # closed workers whose processes are still exiting
        self.stopping = False
        self.housekeeping_due = 0.0
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
        self.socket.setsockopt(zmq.LINGER, 1000)
        self.socket.setsockopt(zmq.ROUTER_MANDATORY, 0)
        self.socket.bind(config.bind)
        self.handlers = {
            "hello": self.op_hello, "list_tasks": lambda r: self.catalogue.list_tasks(),
            "task_spec": lambda r: self.catalogue.task_spec(r["body"]),
            "benchmark_info": lambda r: self.catalogue.benchmark_info(), "ping": self.op_ping,
            "upload_begin": lambda r: self.uploads.begin(r["body"]),
            "upload_chunk": lambda r: self.uploads.chunk(r["body"]),
            "job_status": lambda r: self.jobs.status(r["body"].get("job")),
            "job_result": lambda r: self.jobs.result(r["body"].get("job")),
            "cancel": lambda r: self.jobs.cancel(r["body"].get("job")), "results": lambda r: self.jobs.results(),
        }
        self.deferred = {"open": self.op_open, "submit": self.submissions.submit, **{op: self.op_session for op in SESSION_OPS}}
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
            for _ in range(64):  # drain a burst without starving the workers
                try:
                    frames = self.socket.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                self._on_frames(frames)
        now = time.monotonic()
        if now >= self.housekeeping_due:  # leases, uploads, job processes: a few times a second,
            self.housekeeping_due = now + self.config.poll_ms / 1000  # not on every step's wake-up
            self._reap()
            self.jobs.tick()

    # --- requests ------------------------------------------------------------------------

    def _send(self, route: tuple, frame: bytes) -> None:
        identity, delimited = route
        try:
            parts = [identity, b"", frame] if delimited else [identity, frame]
            self.socket.send_multipart(parts, zmq.NOBLOCK, copy=len(frame) < ZERO_COPY_BYTES)
        except zmq.ZMQError as error:  # the peer is gone; its reply stays cached for a retry
            log.info("reply not delivered: %s", error)

    def _on_frames(self, frames: list[bytes]) -> None:
        identity, rest = frames[0], frames[1:]
        delimited = bool(rest) and rest[0] == b""
        payload = rest[1:] if delimited else rest
        route = (identity, delimited)
        request_id = None
        try:
            if len(payload) != 1:
                raise InvalidArgument(f"a request is exactly one frame after the delimiter; got {len(payload)}")
            message = unpack_frame(payload[0])
            if isinstance(message, dict):
                found = message.get("id")
                request_id = found if isinstance(found, (str, int)) and not isinstance(found, bool) else None
            request = check_request(message)
            request["body"] = decode_values(request["body"])
        except ProtocolError as error:
            self._send(route, pack(reply_error(request_id, error.to_wire())))
            return
        except Exception as error:  # whatever a frame does, the loop survives it
            log.exception("undecodable request")
            self._send(route, pack(reply_error(request_id, InvalidArgument(f"undecodable request: {type(error).__name__}").to_wire())))
            return
        self._dispatch(route, request)

    def _dispatch(self, route: tuple, request: dict) -> None:
        key = request["session"] or ""
        try:
            digest = fingerprint(request["op"], request["body"])
            entry = self.replies.lookup(key, request["id"], digest)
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
        if key == "" or key in self.sessions:
            entry = self.replies.begin(key, request["id"], digest)
        else:  # an unknown session: answer, but keep no table for a token anyone can invent
            entry = Entry(digest)
        op = request["op"]
        try:
            if op not in BODY_FIELDS:
                raise Unimplemented(f"unknown op {op!r:.60}; this server implements {self.ops}")
            _check_fields(op, request["body"])
            if op in self.deferred:
                self.deferred[op](route, request, entry)
                return
            body = self.handlers[op](request)
            self._complete(entry, route, pack(reply_ok(request["id"], body)))
        except ProtocolError as error:
            self._complete(entry, route, pack(reply_error(request["id"], error.to_wire())))
        except Exception as error:  # a server bug must not kill the server
            log.exception("op %s failed", op)
            self._complete(entry, route, pack(reply_error(request["id"], Internal(f"{type(error).__name__}: {error}").to_wire())))

    def _complete(self, entry: Entry, route: tuple, frame: bytes) -> None:
        entry.frame = frame
        self._send(route, frame)
        for waiter in entry.waiters:
            self._send(waiter, frame)
        entry.waiters.clear()

    @property
    def ops(self) -> list[str]:
        return sorted(BODY_FIELDS)

    # --- inline ops ----------------------------------------------------------------------

    def op_hello(self, request: dict) -> dict:
        asked = request["body"].get("protocol", PROTOCOL_VERSION)
        if not isinstance(asked, str):
            raise InvalidArgument("protocol must be a version string such as '1.0'")
        major = asked.split(".")[0]
        if major != str(PROTOCOL_MAJOR):
            raise FailedPrecondition(f"protocol {asked!r:.20} is not supported; this server speaks {PROTOCOL_VERSION}")
        c = self.config
        return {"server": "contactworld-pybullet", "server_version": __version__, "protocol": PROTOCOL_VERSION,
                "benchmark": self.catalogue.benchmark_version, "ops": self.ops,
                "limits": {"max_message_bytes": MAX_MESSAGE_BYTES, "upload_chunk_bytes": c.upload_chunk_bytes,
                           "max_upload_bytes": c.max_upload_bytes, "max_sessions": c.max_sessions,
                           "idle_timeout_s": c.idle_timeout_s}}

    def op_ping(self, request: dict) -> dict:
        body: dict = {"time": time.time()}
        if request["session"] is not None:
            session = self._session(request["session"])
            session.touched = time.monotonic()
            body["session"] = {"t": session.t, "done": session.done, "idle_timeout_s": self.config.idle_timeout_s}
        return body

    # --- sessions ------------------------------------------------------------------------

    def _session(self, token) -> Session:
        if token is None:
            raise InvalidArgument("this op needs the 'session' field of the envelope")
        session = self.sessions.get(token)
        if session is None:
            raise NotFound(f"no session {token!r:.60} (closed, expired or never opened)")
        return session

    def _refill_spares(self) -> None:
        while not self.stopping and len(self.spares) < self.config.spare_workers:
            self.spares.append(Worker("session"))

    def op_open(self, route: tuple, request: dict, entry: Entry) -> None:
        body = request["body"]
        task = self.catalogue.task(body.get("task"))
        offset, pair = self.catalogue.pair(task, body.get("offset"), body.get("pair"))
        modalities = check_modalities(body.get("modalities"))
        seed = body.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
            raise InvalidArgument(f"seed must be an int in [0, 2**32); got {seed!r:.50}")
        if len(self.sessions) >= self.config.max_sessions:
            raise ResourceExhausted(f"all {self.config.max_sessions} sessions are in use; close one or retry later")
        worker = self.spares.pop(0) if self.spares else Worker("session")
        self._refill_spares()
        token = f"s-{secrets.token_hex(12)}"
        info = {"session": token, "task": task, "offset": offset, "pair": pair, "modalities": list(modalities),
                "action": self.catalogue.action_spec(task), "observation": observation_spec(modalities),
                "idle_timeout_s": self.config.idle_timeout_s, "seed": seed}
        session = Session(token, worker, info)
        self.sessions[token] = session
        inner = {"id": request["id"], "op": "open", "body": {"task": task, "offset": offset, "pair": pair,
                                                              "modalities": list(modalities), "seed": seed}}
        self._forward(session, (route, inner, entry))

    def op_session(self, route: tuple, request: dict, entry: Entry) -> None:
        session = self._session(request["session"])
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
        self._end_session(session)

    def _end_session(self, session: Session) -> None:
        self.sessions.pop(session.token, None)
        self.replies.retire_session(session.token)
        session.worker.retire()
        self.retired.append(session.worker)
        for route, inner, entry in session.queue:
            self._complete(entry, route, pack(reply_error(inner["id"], NotFound(f"session {session.token} closed").to_wire())))
        session.queue.clear()

    def _reap(self) -> None:
        cutoff = time.monotonic() - self.config.idle_timeout_s
        for session in [s for s in self.sessions.values() if s.touched < cutoff and s.current is None]:
            log.info("session %s expired", session.token)
            self._end_session(session)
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
        self.socket.close()
        self.context.term()


def _check_fields(op: str, body: dict) -> None:
    unknown = set(body) - BODY_FIELDS[op]
    if unknown:
        raise InvalidArgument(f"{op} does not take {sorted(unknown)}; its fields are {sorted(BODY_FIELDS[op])}")
    missing = REQUIRED_FIELDS.get(op, set()) - set(body)
    if missing:
        raise InvalidArgument(f"{op} needs {sorted(missing)}")
