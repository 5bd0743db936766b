"""Servers of their own for failures: killed workers, idle leases, vanished clients, shutdown.

Each server here runs with the flags its case needs (no spare workers, so the one new
worker after an `open` is that session's; a short idle timeout). Worker processes are
found through /proc as children of the server process.
"""
from __future__ import annotations

import os
import signal

import pytest

from cw_client.shared.protocol import pack, request, unpack
from tests.live_server import LiveServer
from tests.service.conftest import Bystander
from tests.service.wire import (
    OFFSET,
    OPEN_TIMEOUT_MS,
    TASK,
    ZERO,
    Episode,
    Raw,
    descendants,
    error_code,
    expect_error,
    new_id,
    pid_alive,
    raw_msgpack,
    server_answers,
    session_workers,
    wait_children_idle,
    wait_until,
)

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def lone_server(tmp_path_factory):
    """No spare workers: every `open` starts exactly one new worker process."""
    server = LiveServer(tmp_path_factory.mktemp("lone"), "--spare-workers", "0").start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def lone_bystander(lone_server):
    watcher = Bystander(lone_server)
    yield watcher
    watcher.episode.raw.close()


def open_with_worker(server) -> tuple[Episode, int]:
    """Open a session on a server without spares; returns it and its worker's pid."""
    before = set(session_workers(server.process.pid))
    session = Episode(server.address, pair=4)
    new = set(session_workers(server.process.pid)) - before
    assert len(new) == 1, f"expected one new worker process, got {sorted(new)}"
    session.reset()
    session.step()
    return session, new.pop()


def test_a_worker_killed_between_requests_ends_only_its_session(lone_server, lone_bystander):
    session, worker = open_with_worker(lone_server)
    lone_bystander.check()
    os.kill(worker, signal.SIGKILL)
    wait_until(lambda: not pid_alive(worker), 10, "the killed worker to be gone")
    reply = session.call("step", {"action": ZERO})
    assert error_code(reply) in ("INTERNAL", "NOT_FOUND"), reply["error"]
    assert reply["error"]["retryable"] is False
    expect_error(session.call("ping"), "NOT_FOUND")  # the session is closed for good
    expect_error(session.call("reset"), "NOT_FOUND")
    session.raw.close()
    lone_bystander.check()
    replacement, _ = open_with_worker(lone_server)  # the server opens new sessions as before
    replacement.close()
    lone_bystander.check()


def test_a_worker_killed_during_a_step_answers_that_step_internal(lone_server, lone_bystander):
    session, worker = open_with_worker(lone_server)
    os.kill(worker, signal.SIGSTOP)  # the worker takes the step and cannot answer it
    try:
        session.raw.send_bytes(pack(request("step", {"action": ZERO}, request_id=new_id("dying"),
                                            session=session.token)))
        lone_bystander.check()  # a stuck session blocks nobody else (a full round trip meanwhile)
        assert session.raw.receive_frame(timeout_ms=0) is None
    finally:
        os.kill(worker, signal.SIGKILL)
    reply = unpack(session.raw.receive_frame(timeout_ms=10_000))
    error = expect_error(reply, "INTERNAL")
    assert "died" in error["message"] and session.token in error["message"]
    assert reply["id"].startswith("dying-")
    expect_error(session.call("step", {"action": ZERO}), "NOT_FOUND")
    session.raw.close()
    lone_bystander.check()
    assert "Traceback" not in lone_server.log(), "the server loop logged an exception"


def test_sigterm_stops_the_server_with_status_0_while_sessions_are_open(lone_server, lone_bystander):
    open_session, _ = open_with_worker(lone_server)
    lone_bystander.check()
    processes = descendants(lone_server.process.pid)
    assert len(processes) >= 3  # two session workers and the validator at least
    lone_server.process.send_signal(signal.SIGTERM)
    status = lone_server.process.wait(15)  # graceful: the loop stops and its workers go, not a 15 s kill
    assert status == 0, lone_server.log()[-3000:]
    wait_until(lambda: not any(pid_alive(p) for p in processes), 10, "the workers to exit with the server")
    assert "shutting down: 2 sessions" in lone_server.log()
    open_session.raw.close()


# --- idle leases -------------------------------------------------------------------------

IDLE_S = 4.0


@pytest.fixture(scope="module")
def idle_server(tmp_path_factory):
    """A 4 s idle timeout, with three warm spares so that `open` beats the lease, and one validator."""
    server = LiveServer(tmp_path_factory.mktemp("idle"), "--idle-timeout", str(IDLE_S),
                        "--spare-workers", "3", "--validators", "1").start()
    wait_children_idle(server.process.pid)
    yield server
    server.stop()


def test_idle_sessions_uploads_and_vanished_clients_are_reaped(idle_server):
    address, pid = idle_server.address, idle_server.process.pid
    warm = set(session_workers(pid))  # three idle spares and the validator
    assert len(warm) == 4
    keep = Episode(address, pair=5)  # the three opens take the three warm spares
    keep.reset()
    expiring = Episode(address, pair=6)
    expiring.reset()
    expiring.step()
    keep.step()
    vanished = Episode(address, pair=7)
    vanished.reset()
    vanished.step()
    vanished.raw.close()  # gone without `close`, mid-episode
    keep.step()
    with Raw(address) as raw:
        begun = raw.ok("upload_begin", {"size": 2000, "sha256": "0" * 64})
        upload_id = begun["upload"]
        raw.ok("upload_chunk", {"upload": upload_id, "offset": 0, "data": b"x" * 1000})
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": 500, "data": b"y"}),
                     "FAILED_PRECONDITION")
    part = idle_server.state_dir / "uploads" / f"{upload_id}.part"
    assert part.exists()
    keep.step()

    def both_expired() -> bool:
        keep.raw.ok("ping", session=keep.token)  # renews keep's lease, and only keep's
        log = idle_server.log()
        return f"session {expiring.token} expired" in log and f"session {vanished.token} expired" in log

    wait_until(both_expired, IDLE_S + 10, "the idle sessions to be reaped", interval_s=0.5)
    assert f"session {keep.token} expired" not in idle_server.log()
    expect_error(expiring.call("step", {"action": ZERO}), "NOT_FOUND")
    expect_error(expiring.call("ping"), "NOT_FOUND")
    with Raw(address) as raw:
        expect_error(raw.call("ping", session=vanished.token), "NOT_FOUND")
        wait_until(lambda: not part.exists(), IDLE_S + 5, "the aborted upload to be deleted")
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": 1000, "data": b"x"}), "NOT_FOUND")

    def reaped_workers() -> int:
        keep.raw.ok("ping", session=keep.token)
        return len([p for p in warm if not pid_alive(p)])

    wait_until(lambda: reaped_workers() == 2, 10, "the two reaped sessions' worker processes to exit")
    survivors = [p for p in warm if pid_alive(p)]  # keep's worker and the validator
    assert keep.server_t() == keep.t  # the renewed session lives on, untouched
    keep.step()  # answered by its own worker, after the reaping
    assert all(pid_alive(p) for p in survivors), "keep's worker and the validator must live on"
    keep.close()
    wait_until(lambda: len([p for p in warm if not pid_alive(p)]) == 3, 10, "keep's worker to exit after close")
    assert idle_server.alive() and server_answers(address)
    expiring.raw.close()


def test_a_session_does_not_expire_while_it_is_used(idle_server):
    session = Episode(idle_server.address, pair=8)
    session.reset()
    unused = Episode(idle_server.address, pair=9)  # opened after `session`'s last request, then left idle

    def unused_expired() -> bool:
        session.step()  # renews the lease, every interval_s
        return f"session {unused.token} expired" in idle_server.log()

    # Once the unused session has expired, `session` has outlived its idle timeout on renewals alone.
    wait_until(unused_expired, IDLE_S + 10, "the unused session to expire", interval_s=0.5)
    assert session.close()["steps"] == session.t
    unused.raw.close()


def test_a_slow_open_is_not_reaped_before_the_client_can_use_it(tmp_path):
    # The open's worker is held stopped until an upload begun after the open arrived has been
    # reaped: then the open has outlasted the 0.3 s idle timeout, on any machine.
    with LiveServer(tmp_path, "--idle-timeout", "0.3", "--spare-workers", "0") as server:
        before = set(session_workers(server.process.pid))
        opener = Raw(server.address)
        opener.send_bytes(pack(request("open", {"task": TASK, "offset": OFFSET, "pair": 0},
                                       request_id=new_id("slow-open"))))
        worker = wait_until(lambda: min(set(session_workers(server.process.pid)) - before, default=None),
                            60, "the open to spawn its worker")
        os.kill(worker, signal.SIGSTOP)
        try:
            assert opener.receive_frame(timeout_ms=0) is None, "precondition: the open is still in flight"
            with Raw(server.address) as probe:
                sentinel = probe.ok("upload_begin", {"size": 10, "sha256": "0" * 64})["upload"]
            part = server.state_dir / "uploads" / f"{sentinel}.part"
            wait_until(lambda: not part.exists(), 30, "an upload begun during the open to be reaped")
        finally:
            os.kill(worker, signal.SIGCONT)
        frame = opener.receive_frame(timeout_ms=OPEN_TIMEOUT_MS)
        assert frame is not None, "the open got no reply"
        opened = unpack(frame)
        assert opened["ok"] is True, opened.get("error")
        reply = opener.call("reset", session=opened["body"]["session"])
        opener.close()
        assert reply["ok"] is True, reply.get("error")


# --- a frame that crashes the server -----------------------------------------------------

def test_deeply_nested_values_are_refused_not_fatal(tmp_path):
    nested = 0
    for _ in range(600):
        nested = [nested]
    with LiveServer(tmp_path, "--spare-workers", "0") as server:
        with Raw(server.address) as raw:
            raw.send_bytes(raw_msgpack({"v": 1, "id": "deep", "op": "hello", "body": {"client": nested}}))
            frame = raw.receive_frame(timeout_ms=3000)
        alive = server.alive()
        assert alive, f"the server died:\n{server.log()[-1500:]}"
        expect_error(unpack(frame), "INVALID_ARGUMENT")
