"""The ContactWorld protocol v1 client: one REQ socket, one method per op (docs/protocol.md).

Lazy Pirate (the ZeroMQ guide's reliable request-reply): every request waits at most
`timeout_s` for its reply; on timeout the REQ socket is closed and reopened, because a REQ
socket that lost its reply can never send again, and the request is sent again with the
**same id**. The server caches replies by id, so a retried `step` is not taken twice and a
retried `open` opens no second session. After `retries` retries the call raises
DeadlineExceeded. Every `ok: false` reply is raised as its typed exception (shared/errors.py).

With `server_key` and `client_key` the connection is CURVE-encrypted and authenticated
(docs/protocol.md, "Security"): the server admits only clients whose public key it knows,
and a wrong key gets no reply at all (so it ends as DeadlineExceeded, not as an error;
its message says what to check, and how to set a key when none is set).

`Client()` needs no arguments where the environment or the config file says where the
server is (CW_SERVER, CW_KEY, CW_SERVER_KEY, CW_CONFIG: cw_client/settings.py), exactly
as `cw` finds it; each argument given wins over its setting.

Not thread-safe: a REQ socket carries one request at a time; use one Client per thread.
"""
from __future__ import annotations

import itertools
import os
import secrets
import time
from typing import Any, cast

import numpy as np
import zmq

from cw_client.keys import client_key_pair, make_curve_client, server_public_key
from cw_client.replies import (
    BenchmarkInfoReply,
    CancelReply,
    CloseReply,
    HelloReply,
    JobResultReply,
    JobStatusReply,
    ListTasksReply,
    OpenReply,
    PingReply,
    PublishReply,
    ResetReply,
    ResultsReply,
    RunBeginReply,
    StepReply,
    SubmitReply,
    TaskSpecReply,
    UploadAbortReply,
    UploadBeginReply,
    UploadChunkReply,
)
from cw_client.settings import Settings, load_settings
from cw_client.shared.errors import DeadlineExceeded, InvalidArgument, error_from_wire
from cw_client.shared.protocol import PROTOCOL_VERSION, pack, request, unpack

ServerKey = str | bytes | os.PathLike
ClientKey = str | os.PathLike | tuple[bytes, bytes]
# Why a silent server may be silent, for the message of DeadlineExceeded before any reply came.
NO_KEY_HINT = ("The server may require a CURVE key (a server run with --auth answers no one without): set "
               "CW_SERVER_KEY (its server.key or z85 text) and CW_KEY (your NAME.key_secret), or `server_key` and "
               "`key` in the config file ($CW_CONFIG, default ~/.config/cw/config.toml), or pass server_key= and "
               "client_key= (cw: --server-key and --key).")
WRONG_KEY_HINT = "Does the server know your key (CW_KEY), and is CW_SERVER_KEY its server.key?"


class Client:
    """A connection to one ContactWorld server.

    Methods return the reply `body` of their op exactly as docs/protocol.md section 5
    describes it, typed by the TypedDicts of `cw_client.replies`."""

    def __init__(self, address: str | None = None, *, timeout_s: float = 30.0, retries: int = 3,
                 name: str = "cw-client", server_key: ServerKey | None = None, client_key: ClientKey | None = None,
                 probe_s: float | None = None, settings: Settings | None = None) -> None:
        """`address`: the server (tcp://host:port); `server_key`: the server's public key
        (z85 text or a .key file); `client_key`: this user's NAME.key_secret file. Each one
        left out comes from `settings`, by default `load_settings()` (the environment, then
        the config file, then loopback without CURVE; read only when something is left
        out); pass `settings=Settings()` to ignore the environment, e.g. for a server this
        program started itself. CURVE needs both keys or neither. With `probe_s`, the first
        call is preceded by a `ping` that must be answered within that many seconds, so
        that an address where nothing listens (or keys the server refuses) fails fast."""
        if timeout_s <= 0 or retries < 0:
            raise ValueError(f"timeout_s must be > 0 and retries >= 0; got {timeout_s}, {retries}")
        if address is None or server_key is None or client_key is None:
            settings = load_settings() if settings is None else settings
            address = address or settings.server
            server_key = settings.server_key if server_key is None else server_key
            client_key = settings.key if client_key is None else client_key
        self._curve = None
        if server_key is not None and client_key is not None:
            self._curve = (server_public_key(server_key), client_key_pair(client_key))
        elif server_key is not None or client_key is not None:
            raise ValueError("CURVE needs both the server's public key and your key pair; only the "
                             f"{'server key' if client_key is None else 'client key'} is set "
                             "(CW_SERVER_KEY and CW_KEY, or server_key= and client_key=)")
        self.address = address
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.name = name
        # A random prefix keeps ids unique across processes: the server's reply cache is keyed by id.
        self._id_prefix = secrets.token_hex(8)
        # One routing id for every socket this client opens: without authentication the server
        # keeps session-less replies per routing id, so a retry on a new socket finds its reply.
        self._routing_id = b"cw-" + secrets.token_bytes(12)
        self._counter = itertools.count(1)
        self._probe_s = probe_s
        self._answered = False  # a reply ever came: a later silence is no key problem
        self._context: zmq.Context = zmq.Context.instance()
        self._socket: zmq.Socket | None = None

    # --- transport ---------------------------------------------------------------------

    def _connect(self) -> zmq.Socket:
        if self._socket is None:
            sock = self._context.socket(zmq.REQ)
            sock.setsockopt(zmq.LINGER, 0)  # a closed socket must not keep resending a dead request
            sock.setsockopt(zmq.ROUTING_ID, self._routing_id)
            if self._curve is not None:
                make_curve_client(sock, *self._curve)
            sock.connect(self.address)
            self._socket = sock
        return self._socket

    def _drop_socket(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def next_id(self) -> str:
        """A fresh request id: this client's random prefix and a counter."""
        return f"{self._id_prefix}-{next(self._counter)}"

    def call(self, op: str, body: dict | None = None, *, session: str | None = None) -> dict:
        """Send one request and return its reply body; raises the reply's typed error, or
        DeadlineExceeded when no reply came after all retries."""
        if self._probe_s is not None:
            self._probe(self._probe_s)
        request_id = self.next_id()
        frame = pack(request(op, body, request_id=request_id, session=session))
        for _attempt in range(self.retries + 1):
            reply = self._exchange(frame, request_id)
            if reply is not None:
                if reply.get("ok") is True:
                    return reply.get("body") or {}
                raise error_from_wire(reply.get("error") or {})
            self._drop_socket()
        raise DeadlineExceeded(f"no reply from {self.address} to {op!r} (id {request_id}) within "
                               f"{self.timeout_s:g} s, {self.retries + 1} attempts.{self._silence_hint()}")

    def _silence_hint(self) -> str:
        """What to check when the server never answered this client: a CURVE server drops
        every message of a client without (the right) keys, which looks like no server."""
        if self._answered:
            return ""
        return " " + (WRONG_KEY_HINT if self._curve else NO_KEY_HINT)

    def _probe(self, probe_s: float) -> None:
        self._probe_s = None
        request_id = self.next_id()
        timeout_s, self.timeout_s = self.timeout_s, probe_s
        try:
            reply = self._exchange(pack(request("ping", request_id=request_id)), request_id)
        finally:
            self.timeout_s = timeout_s
        if reply is None:
            self._drop_socket()
            self._probe_s = probe_s
            raise DeadlineExceeded(f"nothing answers at {self.address} within {probe_s:g} s: is the server "
                                   f"running?{self._silence_hint()}")

    def _exchange(self, frame: bytes, request_id: str) -> dict | None:
        """Send FRAME and wait up to timeout_s for the reply to REQUEST_ID; None on timeout.

        A reply to another id (or one that is not a protocol map) is discarded and the same
        request sent again on the same socket: the server answers a repeated id from its
        cache, so this costs no second execution. An error reply with `id: null` is the
        server refusing our frame itself, so it is returned as ours."""
        sock = self._connect()
        sock.send(frame)
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining_ms = (deadline - time.monotonic()) * 1000
            if remaining_ms <= 0 or not sock.poll(int(remaining_ms), zmq.POLLIN):
                return None
            # copy=False: the frame is decoded straight from ZeroMQ's buffer; a copy of a large
            # reply first (1.5 MB with all six observations) cost more than the decoding itself
            reply = _decode_reply(sock.recv(copy=False).buffer)
            self._answered = True
            if reply is not None and (reply.get("id") == request_id
                                      or (reply.get("id") is None and reply.get("ok") is False)):
                return reply
            sock.send(frame)

    def close(self) -> None:
        """Close the socket (the shared ZeroMQ context stays for other clients)."""
        self._drop_socket()

    def __enter__(self) -> Client:
        """The client itself; leaving the `with` block closes its socket."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the socket, whether or not the block raised (the exception propagates)."""
        self.close()

    # --- server ------------------------------------------------------------------------

    def hello(self) -> HelloReply:
        """Server and benchmark versions, the ops it knows and its limits."""
        return cast(HelloReply, self.call("hello", {"client": self.name, "protocol": PROTOCOL_VERSION}))

    def list_tasks(self) -> ListTasksReply:
        """The server's tasks: id, category, description, action_dim and max_steps of each."""
        return cast(ListTasksReply, self.call("list_tasks"))

    def task_spec(self, task: str, modalities: list[str] | tuple[str, ...] | None = None) -> TaskSpecReply:
        """TASK's action and observation specs (of MODALITIES; None: all keys), workspace, arm
        force limit and offsets with their pair counts: what a policy needs before `open`."""
        return cast(TaskSpecReply, self.call("task_spec", _present(task=task, modalities=_list(modalities))))

    def benchmark_info(self) -> BenchmarkInfoReply:
        """The benchmark runs and jobs are scored on: version, split, offsets and the pair
        counts of each task (never states)."""
        return cast(BenchmarkInfoReply, self.call("benchmark_info"))

    def ping(self, session: str | None = None) -> PingReply:
        """Server time; with a session also its state, and the session's lease is renewed."""
        return cast(PingReply, self.call("ping", session=session))

    # --- sessions ------------------------------------------------------------------------

    def open_session(self, task: str, offset: int, pair: int, *,
                     modalities: list[str] | tuple[str, ...] | None = None, seed: int | None = None) -> OpenReply:
        """Open one episode of a benchmark pair; the body carries the session token."""
        return cast(OpenReply, self.call("open", _present(task=task, offset=int(offset), pair=int(pair),
                                          modalities=_list(modalities), seed=None if seed is None else int(seed))))

    def run_begin(self, task: str, modalities: list[str] | tuple[str, ...], name: str, *,
                  offsets: list[int] | None = None, pairs_per_offset: int | None = None) -> RunBeginReply:
        """Begin a scored action-stream run: the server fixes the pairs and their order, plays
        them one episode at a time in the returned session and stores the run as job `job`."""
        return cast(RunBeginReply, self.call("run_begin", _present(
            task=task, modalities=_list(modalities), name=name, offsets=_list(offsets),
            pairs_per_offset=pairs_per_offset)))

    def reset(self, session: str) -> ResetReply:
        """Practice: restart the pair. Scored run: start the next episode (refused once the
        current one has been stepped and is not over)."""
        return cast(ResetReply, self.call("reset", session=session))

    def step(self, session: str, action: Any) -> StepReply:
        """One step; the action travels as a float32 array (the action spec's dtype)."""
        try:
            wire_action = np.asarray(action, dtype=np.float32)
        except (TypeError, ValueError) as error:
            raise InvalidArgument(f"action is not numeric: {error}") from None
        return cast(StepReply, self.call("step", {"action": wire_action}, session=session))

    def close_session(self, session: str) -> CloseReply:
        """End the session; the body's `record` is the episode record."""
        return cast(CloseReply, self.call("close", session=session))

    # --- checkpoint jobs -----------------------------------------------------------------

    def upload_begin(self, size: int, sha256: str) -> UploadBeginReply:
        """Announce a checkpoint upload of SIZE bytes with digest SHA256; the reply's upload id
        and `chunk_bytes` drive `upload_chunk` (`cw_client.jobs.upload` does it all)."""
        return cast(UploadBeginReply, self.call("upload_begin", {"size": int(size), "sha256": sha256}))

    def upload_chunk(self, upload: str, offset: int, data: bytes) -> UploadChunkReply:
        """Send the next DATA (at most `chunk_bytes`) of UPLOAD; OFFSET must equal the bytes
        received so far (FailedPrecondition otherwise, naming the expected offset)."""
        body = {"upload": upload, "offset": int(offset), "data": bytes(data)}
        return cast(UploadChunkReply, self.call("upload_chunk", body))

    def upload_abort(self, upload: str) -> UploadAbortReply:
        """Give an unfinished upload up: the server frees its slot and bytes now instead of
        after its idle timeout (uploads count against `max_uploads`)."""
        return cast(UploadAbortReply, self.call("upload_abort", {"upload": upload}))

    def submit(self, upload: str, task: str, *, pairs_per_offset: int | None = None,
               offsets: list[int] | None = None, seeds: list[int] | None = None, name: str | None = None,
               rollout_precision: str | None = None) -> SubmitReply:
        """Queue a checkpoint job for a complete upload; omitted options take the server's defaults."""
        body = _present(upload=upload, task=task, pairs_per_offset=pairs_per_offset, offsets=_list(offsets),
                        seeds=_list(seeds), name=name, rollout_precision=rollout_precision)
        return cast(SubmitReply, self.call("submit", body))

    def job_status(self, job: str) -> JobStatusReply:
        """JOB's state, progress and log tail; poll it (`cw_client.jobs.wait`) until the job ends."""
        return cast(JobStatusReply, self.call("job_status", {"job": job}))

    def job_result(self, job: str) -> JobResultReply:
        """A finished JOB's metrics summary; FailedPrecondition while it is queued or running,
        Cancelled if it was cancelled."""
        return cast(JobResultReply, self.call("job_result", {"job": job}))

    def cancel(self, job: str) -> CancelReply:
        """Stop a queued or running job (its state becomes `cancelled`); a finished job is
        left as it is and its state returned."""
        return cast(CancelReply, self.call("cancel", {"job": job}))

    def publish(self, job: str) -> PublishReply:
        """List one of your jobs in everyone's `results` (once it is finished); until then
        its entry is listed to its owner (and admins) only."""
        return cast(PublishReply, self.call("publish", {"job": job}))

    def unpublish(self, job: str) -> PublishReply:
        """Stop listing a job in others' `results`; it stays in yours."""
        return cast(PublishReply, self.call("unpublish", {"job": job}))

    def results(self) -> ResultsReply:
        """Every finished entry of the results store that you may see (published ones and your
        own), oldest first: what leaderboards are built from."""
        return cast(ResultsReply, self.call("results"))


def _decode_reply(frame: bytes | memoryview) -> dict | None:
    try:
        reply = unpack(frame)
    except InvalidArgument:
        return None
    return reply if isinstance(reply, dict) else None


def _list(values: list | tuple | None) -> list | None:
    return None if values is None else list(values)


def _present(**fields: Any) -> dict:
    """The fields that were given: an omitted option must not reach the server as nil."""
    return {k: v for k, v in fields.items() if v is not None}
