"""Hand-made protocol traffic for the service tests: raw REQ/DEALER sockets, no client library.

The client library refuses to send malformed messages; these helpers send exactly the
bytes a test asks for, and decode replies with the shared codec (cw_client.shared.protocol).
"""
from __future__ import annotations

import itertools
import os
import time
from pathlib import Path

import msgpack
import zmq

from cw_client.keys import make_curve_client
from cw_client.shared.checkpoint_archive import canonical_tar, folder_members
from cw_client.shared.protocol import pack, request, unpack

TASK = "insertion_usb"
OFFSET = 12  # budget 15 for every pair of this offset
BUDGET = 15
ZERO = [0.0] * 6
REFERENCE = Path(__file__).resolve().parents[2] / "assets" / "reference" / "insertion_usb_pointcloud_ff"
OPEN_TIMEOUT_MS = 120_000  # a cold `open` spawns and imports a worker process; generous on 2 busy cores

_ids = itertools.count()


def new_id(prefix: str = "t") -> str:
    return f"{prefix}-{os.getpid()}-{next(_ids)}"


class Raw:
    """One REQ (or DEALER) socket connected to the server; `curve` = (server public key,
    (client public, client secret)) makes it a CURVE client."""

    def __init__(self, address: str, *, dealer: bool = False, curve: tuple | None = None) -> None:
        self.address = address
        self.dealer = dealer
        self.socket = zmq.Context.instance().socket(zmq.DEALER if dealer else zmq.REQ)
        self.socket.setsockopt(zmq.LINGER, 0)
        if curve is not None:
            make_curve_client(self.socket, *curve)
        self.socket.connect(address)

    # bytes level
    def send_frames(self, frames: list[bytes]) -> None:
        self.socket.send_multipart(([b""] if self.dealer else []) + list(frames))

    def send_bytes(self, frame: bytes) -> None:
        self.send_frames([frame])

    def receive_frame(self, timeout_ms: int = 30_000) -> bytes | None:
        """The reply frame, or None after timeout_ms."""
        if not self.socket.poll(timeout_ms):
            return None
        frames = self.socket.recv_multipart()
        if self.dealer:
            assert frames[0] == b"", frames
            frames = frames[1:]
        assert len(frames) == 1, f"a reply is one frame, got {len(frames)}"
        return frames[0]

    def exchange(self, frame: bytes, timeout_ms: int = 30_000) -> dict:
        """Send one frame and return the decoded reply (fails the test on timeout)."""
        self.send_bytes(frame)
        reply = self.receive_frame(timeout_ms)
        assert reply is not None, f"no reply within {timeout_ms} ms"
        return unpack(reply)

    # message level
    def call(self, op: str, body: dict | None = None, *, session: str | None = None,
             request_id: str | None = None, timeout_ms: int = 30_000) -> dict:
        message = request(op, body, request_id=request_id or new_id(op), session=session)
        return self.exchange(pack(message), timeout_ms)

    def ok(self, op: str, body: dict | None = None, **kwargs) -> dict:
        """The body of a successful reply (fails the test on an error reply)."""
        reply = self.call(op, body, **kwargs)
        assert reply["ok"], f"{op} failed: {reply.get('error')}"
        return reply["body"]

    def close(self) -> None:
        self.socket.close(0)

    def __enter__(self) -> Raw:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def error_code(reply: dict) -> str:
    assert reply["v"] == 1, reply
    assert reply["ok"] is False, f"expected an error reply, got ok with {sorted(reply.get('body', {}))}"
    error = reply["error"]
    assert {"code", "message", "retryable"} <= set(error) <= {"code", "message", "retryable", "retry_after_s"}, error
    assert isinstance(error["message"], str) and error["message"], error
    return error["code"]


def expect_error(reply: dict, code: str) -> dict:
    assert error_code(reply) == code, reply["error"]
    return reply["error"]


class Episode:
    """One session opened over its own REQ socket, tracking t as the server reports it."""

    def __init__(self, address: str, *, offset: int = OFFSET, pair: int = 0, modalities: list[str] | None = None,
                 seed: int | None = None, curve: tuple | None = None) -> None:
        self.raw = Raw(address, curve=curve)
        body = {"task": TASK, "offset": offset, "pair": pair}
        if modalities is not None:
            body["modalities"] = modalities
        if seed is not None:
            body["seed"] = seed
        self.info = self.raw.ok("open", body, timeout_ms=OPEN_TIMEOUT_MS)
        self.token = self.info["session"]
        self.budget = self.info["budget"]
        self.t: int | None = None
        self.done = False

    def call(self, op: str, body: dict | None = None, **kwargs) -> dict:
        return self.raw.call(op, body, session=self.token, **kwargs)

    def reset(self) -> dict:
        body = self.raw.ok("reset", session=self.token)
        assert body["t"] == 0 and body["budget"] == self.budget
        self.t, self.done = 0, False
        return body

    def step(self, action=None) -> dict:
        """One good step; asserts t advanced by exactly one."""
        if self.t is None or self.done:
            self.reset()
        body = self.raw.ok("step", {"action": ZERO if action is None else action}, session=self.token)
        assert body["t"] == self.t + 1, f"t went from {self.t} to {body['t']}"
        self.t, self.done = body["t"], body["done"]
        return body

    def server_t(self) -> int:
        return self.raw.ok("ping", session=self.token)["session"]["t"]

    def sync(self) -> int:
        """Take t and done from the server (after a case that may have stepped unexpectedly,
        e.g. an expected failure); reset first when the budget is nearly spent. Returns t."""
        state = self.raw.ok("ping", session=self.token)["session"]
        self.t, self.done = state["t"], state["done"]
        if self.done or self.t >= self.budget - 2:
            self.reset()
        return self.t

    def close(self) -> dict:
        return self.raw.ok("close", session=self.token)["record"]


def server_answers(address: str) -> bool:
    """A fresh socket's hello is answered ok within 10 s."""
    with Raw(address) as raw:
        raw.send_bytes(pack(request("hello", {"protocol": "1.0"}, request_id=new_id("hello"))))
        frame = raw.receive_frame(10_000)
        return frame is not None and unpack(frame)["ok"] is True


def reference_tar() -> bytes:
    """The reference checkpoint folder as its canonical archive (the client's writer)."""
    return canonical_tar(folder_members(REFERENCE))


def upload(raw: Raw, data: bytes, sha256: str | None = None) -> str:
    """Upload `data` in chunks; returns the upload id. `sha256` overrides the announced digest."""
    import hashlib

    begun = raw.ok("upload_begin", {"size": len(data), "sha256": sha256 or hashlib.sha256(data).hexdigest()})
    step = begun["chunk_bytes"]
    for offset in range(0, len(data), step):
        received = raw.ok("upload_chunk", {"upload": begun["upload"], "offset": offset,
                                           "data": data[offset:offset + step]})
        assert received["received"] == min(len(data), offset + step)
    return begun["upload"]


def wait_job(raw: Raw, job: str, states=("done", "failed", "cancelled"), timeout_s: float = 240.0,
             until=None) -> dict:
    """Poll job_status until its state is in `states` (or `until(status)` holds)."""
    deadline = time.monotonic() + timeout_s
    while True:
        status = raw.ok("job_status", {"job": job})
        if (until(status) if until else status["state"] in states):
            return status
        assert time.monotonic() < deadline, f"job {job} still {status['state']} after {timeout_s} s: {status}"
        time.sleep(0.5)


def _stat(pid: int) -> list[str] | None:
    """Fields of /proc/PID/stat after the command name (field 3 onwards), None if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rindex(")") + 2:].split()


def children(pid: int) -> list[int]:
    """Direct child pids of `pid`, read from /proc (psutil is not a dependency)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            fields = _stat(int(entry))
            if fields is not None and int(fields[1]) == pid and fields[0] != "Z":
                found.append(int(entry))
    return sorted(found)


def descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        kids = children(todo.pop())
        found += kids
        todo += kids
    return sorted(found)


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def session_workers(server_pid: int) -> list[int]:
    """The server's multiprocessing children (session workers, spares and the validator)."""
    return [p for p in children(server_pid) if "--multiprocessing-fork" in cmdline(p)]


def pid_alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] != "Z"


def cpu_ticks(pid: int) -> int:
    fields = _stat(pid)
    return 0 if fields is None else int(fields[11]) + int(fields[12])


def wait_children_idle(server_pid: int, quiet_s: float = 1.0, timeout_s: float = 120.0) -> None:
    """Wait until no child of the server used CPU for `quiet_s`: spare workers have finished
    their imports and wait for work (the server does not report their readiness)."""
    deadline = time.monotonic() + timeout_s
    previous = None
    while time.monotonic() < deadline:
        now = {p: cpu_ticks(p) for p in children(server_pid)}
        if now == previous:
            return
        previous = now
        time.sleep(quiet_s)
    raise AssertionError(f"the server's children did not go idle within {timeout_s} s")


def counted(status: dict) -> tuple[int, int]:
    """(done, total) of a job status's progress (which carries an ETA besides)."""
    return status["progress"]["done"], status["progress"]["total"]


def wait_until(predicate, timeout_s: float, what: str, interval_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(interval_s)


def raw_msgpack(obj) -> bytes:
    """msgpack bytes with no codec conversions (for ext types and odd values)."""
    return msgpack.packb(obj, use_bin_type=True)
