"""The evaluation server: one ROUTER socket, a poll loop, work in worker processes.

The loop never simulates. Every op has one entry in the op table (ops.py: its fields, the
required ones, its handler, whether it needs a session). Cheap ops (hello, catalogue,
jobs, uploads) are answered inline; session ops go to the session's own worker process
(sessions.py routes them: practice sessions from `open`, scored runs from `run_begin`),
checkpoint validation to a validator process, evaluations to job processes (jobs.py). Every request gets exactly one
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
from pathlib import Path

import zmq

from cw_client import __version__
from cw_client.errors import (
    FailedPrecondition,
    Internal,
    InvalidArgument,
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
)
from cw_server.eval.store import ResultStore
from cw_server.service import intake
from cw_server.service.access import Caller, may_see, object_id
from cw_server.service.audit import AUDITED, AuditLog
from cw_server.service.auth import enable_curve, is_loopback
from cw_server.service.catalogue import Catalogue, check_modalities, observation_spec
from cw_server.service.config import ServerConfig
from cw_server.service.intake import Route
from cw_server.service.jobs import STREAM, Job, JobQueue, spec_from_body
from cw_server.service.limits import brief, is_int
from cw_server.service.ops import Op, op
from cw_server.service.quotas import Quotas
from cw_server.service.replies import Entry, ReplyCache, fingerprint
from cw_server.service.sessions import Session, Sessions
from cw_server.service.submissions import Submissions
from cw_server.service.uploads import UploadStore
from cw_server.service.workers import Worker

__all__ = ["Server", "ServerConfig"]

log = logging.getLogger("cw_server.service")

ZERO_COPY_BYTES = 64 * 1024  # replies this large (observations) go to ZeroMQ without a copy
MAX_CLIENT_NAME = 100


class InsecureBind(ValueError):
    """A non-loopback address without authentication (and without --insecure)."""


class Server:
    def __init__(self, config: ServerConfig) -> None:
        if config.auth_dir is None and not config.insecure and not is_loopback(config.bind):
            raise InsecureBind(f"refusing to bind {config.bind} without authentication: anyone who can reach it "
                               "could use this server; pass --auth DIR (CURVE keys) or, on a trusted network, "
                               "--insecure")
        self.config = config
        # Runs and jobs are scored on `catalogue` (the --benchmark split); practice sessions
        # always play the public dev split, so a private test split is never practised on.
        self.practice = Catalogue()
        self.catalogue = Catalogue(config.benchmark_dir) if config.benchmark_dir is not None else self.practice
        self.catalogue.specs  # noqa: B018 - build the task table before the first client waits for it
        self.replies = ReplyCache(max_bytes=config.reply_cache_bytes)
        state = Path(config.state_dir)
        self.uploads = UploadStore(state / "uploads", max_bytes=config.max_upload_bytes,
                                   chunk_bytes=config.upload_chunk_bytes)
        self.store = ResultStore.in_state_dir(state)
        self.jobs = JobQueue(state / "jobs", self.store, parallel=config.job_parallel, retries=config.job_retries,
                             backend=config.backend, ray_address=config.ray_address)
        self.quotas = Quotas(config.quota, config.user_quotas)
        self.quotas.restore_submissions(self.jobs.jobs.values())
        self.audit = AuditLog(state / "audit.jsonl")
        self.sessions = Sessions(self._complete, spare_workers=config.spare_workers, on_end=self._session_ended,
                                 on_run_finished=self._run_finished)
        self.submissions = Submissions(self.catalogue, self.uploads, self.jobs, job_threads=config.job_threads,
                                       limits=config.limits, quotas=self.quotas, complete=self._complete,
                                       benchmark=self._benchmark_argument())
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
        self.op_table = self._op_table()

    def _op_table(self) -> dict[str, Op]:
        """Every op the server implements (docs/protocol.md section 5), one entry each."""
        jobs, uploads = self.jobs, self.uploads

        def job_op(method):
            return lambda r, c: method(object_id(r["body"], "job"), c)

        return {
            "hello": op(self.op_hello, "client protocol"),
            "list_tasks": op(lambda r, c: self.catalogue.list_tasks()),
            "task_spec": op(lambda r, c: self.catalogue.task_spec(r["body"]), "task modalities"),
            "benchmark_info": op(lambda r, c: self.catalogue.benchmark_info()),
            "ping": op(self.op_ping),
            "open": op(self.op_open, "task offset pair modalities seed", replies_later=True),
            "run_begin": op(self.op_run_begin, "task modalities offsets pairs_per_offset name", "task modalities name",
                            replies_later=True),
            "reset": op(self.op_session, session=True, replies_later=True),
            "step": op(self.op_session, "action", "action", session=True, replies_later=True),
            "close": op(self.op_session, session=True, replies_later=True),
            "upload_begin": op(self.op_upload_begin, "size sha256"),
            "upload_chunk": op(lambda r, c: uploads.chunk(object_id(r["body"], "upload"), r["body"], c),
                               "upload offset data"),
            "upload_abort": op(lambda r, c: uploads.abort(object_id(r["body"], "upload"), c), "upload"),
            "submit": op(self.submissions.submit, "upload task pairs_per_offset offsets seeds name rollout_precision",
                         replies_later=True),
            "job_status": op(job_op(jobs.status), "job"),
            "job_result": op(job_op(jobs.result), "job"),
            "cancel": op(job_op(jobs.cancel), "job"),
            "results": op(lambda r, c: jobs.results(c)),
            "publish": op(lambda r, c: jobs.publish(object_id(r["body"], "job"), c, True), "job"),
            "unpublish": op(lambda r, c: jobs.publish(object_id(r["body"], "job"), c, False), "job"),
        }

    def _benchmark_argument(self) -> str | None:
        """The pairs folder that workers and jobs are told to score on (None: the shipped one)."""
        return None if self.config.benchmark_dir is None else str(Path(self.config.benchmark_dir).resolve())

    # --- the loop ------------------------------------------------------------------------

    def serve_forever(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._request_stop)
        self.sessions.refill_spares()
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
        return self.sessions.workers() + ([validator] if validator else [])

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
        session = self.sessions.lookup(token) if token is not None else None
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
            entry_of_op = self.op_table.get(op)
            if entry_of_op is None:
                raise Unimplemented(f"unknown op {brief(op)}; this server implements {self.ops}")
            entry_of_op.check_body(op, request["body"])
            if entry_of_op.session and token is None:
                raise InvalidArgument("this op needs the 'session' field of the envelope")
            if entry_of_op.replies_later:
                entry_of_op.handler(route, request, entry, caller)
                return
            body = entry_of_op.handler(request, caller)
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
        return sorted(self.op_table)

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
                "benchmark": self.catalogue.benchmark_version, "split": self.catalogue.split, "ops": self.ops,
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
            session = self.sessions.get(request["session"], caller)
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

    def _check_session_room(self, caller: Caller) -> None:
        self.quotas.check_sessions(caller.user, self.sessions.held_by(caller.user),
                                   self.config.session_limit(caller.user))
        if len(self.sessions) >= self.config.max_sessions:
            raise ResourceExhausted(f"all {self.config.max_sessions} sessions are in use; close one or retry later")

    def op_open(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        """A practice session on one pair of the public dev split."""
        body = request["body"]
        task = self.practice.task(body.get("task"))
        offset, pair = self.practice.pair(task, body.get("offset"), body.get("pair"))
        modalities = check_modalities(body.get("modalities"))
        seed = body.get("seed", 0)
        if not is_int(seed) or not 0 <= seed < 2**32:
            raise InvalidArgument(f"seed must be an int in [0, 2**32); got {brief(seed)}")
        self._check_session_room(caller)
        token = f"s-{secrets.token_hex(12)}"
        info = {"session": token, "task": task, "offset": offset, "pair": pair, "modalities": list(modalities),
                "action": self.practice.action_spec(task), "observation": observation_spec(modalities),
                "idle_timeout_s": self.config.idle_timeout_s, "seed": seed, "split": self.practice.split,
                "benchmark": self.practice.benchmark_version}
        inner = {"id": request["id"], "op": "open", "body": {
            "task": task, "offset": offset, "pair": pair, "modalities": list(modalities), "seed": seed,
            "benchmark": str(self.practice.directory)}}
        self.sessions.start(token, info, caller.user, (route, inner, entry))

    def op_run_begin(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        """A scored action-stream run: the server fixes the pairs, records the episodes and
        stores the run as a job of kind "stream"."""
        body = request["body"]
        task = self.catalogue.scored_task(body.get("task"))
        if body.get("modalities") is None:
            raise InvalidArgument("run_begin needs modalities: the observation keys the policy consumes")
        modalities = check_modalities(body.get("modalities"))
        spec = spec_from_body(body, task, 1, self.config.limits, benchmark=self._benchmark_argument())
        if spec.name is None:
            raise InvalidArgument("run_begin needs a name for the run")
        self._check_session_room(caller)
        self.quotas.check_jobs(caller.user, self.jobs.queued_by(caller.user))
        self.quotas.check_submission(caller.user, task)
        plan = [[p.offset, p.pair] for p in spec.pairs()]
        job = Job(id=self.jobs.new_id(), name=spec.name, task=task, spec=spec.to_dict(), checkpoint_sha256=None,
                  total=len(plan), owner=caller.user, kind=STREAM, split=self.catalogue.split,
                  benchmark_version=self.catalogue.benchmark_version, modalities=list(modalities))
        self.jobs.begin_run(job)
        self.quotas.record_submission(caller.user, task)
        token = f"s-{secrets.token_hex(12)}"
        info = {"session": token, "job": job.id, "task": task, "name": spec.name, "modalities": list(modalities),
                "offsets": list(spec.offsets), "pairs_per_offset": spec.pairs_per_offset,
                "action": self.catalogue.action_spec(task), "observation": observation_spec(modalities),
                "idle_timeout_s": self.config.idle_timeout_s, "split": self.catalogue.split,
                "benchmark": self.catalogue.benchmark_version}
        submission = {"kind": STREAM, "name": spec.name, "job": job.id, "modalities": list(modalities)}
        inner = {"id": request["id"], "op": "run_begin", "body": {
            "task": task, "plan": plan, "modalities": list(modalities), "folder": str(self.jobs.folder(job.id)),
            "submission": submission, "pairs_per_offset": spec.pairs_per_offset,
            "benchmark": str(self.catalogue.directory)}}
        self.sessions.start(token, info, caller.user, (route, inner, entry), run=job.id)

    def op_session(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        session = self.sessions.get(request["session"], caller)
        body = request["body"]
        self.sessions.forward(session, (route, {"id": request["id"], "op": request["op"], "body": body}, entry))

    def _on_worker(self, worker: Worker) -> None:
        if worker is self.submissions.validator:
            self.submissions.on_validator()
        elif self.sessions.owns(worker):
            self.sessions.on_worker(worker)

    def _run_finished(self, session: Session) -> None:
        """A scored run's last episode ended: its summary is written; finish its job."""
        if session.run is not None:
            self.jobs.finish_run(session.run)

    def _session_ended(self, session: Session, reason: str | None) -> None:
        if reason is not None:
            self.audit.record(session.owner, "session_end", reason, session=session.token)
        self.replies.retire_session(session.token)
        if session.run is not None and not session.run_finished:
            self.jobs.abandon_run(session.run, f"the run's session ended ({reason or 'closed'}) before its last "
                                               "episode; the episodes played are kept in its folder")

    def _reap(self) -> None:
        for session in self.sessions.reap(self.config.idle_timeout_s):
            log.info("session %s expired", session.token)
        self.uploads.reap(self.config.idle_timeout_s)

    # --- shutdown ------------------------------------------------------------------------

    def shutdown(self) -> None:
        log.info("shutting down: %d sessions, %d running jobs", len(self.sessions), len(self.jobs.running))
        self.stopping = True
        self.sessions.shutdown()
        self.submissions.stop()
        self.jobs.stop()
        self.audit.close()
        self.store.close()
        self.socket.close()
        if self.authenticator is not None:
            self.authenticator.stop()
        self.context.term()

