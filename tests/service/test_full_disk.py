"""A full disk is an error, not a death (issue 22, item 1).

The real server runs with its state folder on a small tmpfs, and a client fills it over
real sockets with an upload. Every request then gets exactly one reply, the typed error
(RESOURCE_EXHAUSTED) for what needs room; the upload file holds exactly the bytes that
were acknowledged; the audit log never keeps a torn line; a bystander session keeps
stepping; a session that expires meanwhile does not stop the server; and once space is
freed everything works again. What a client sends cannot fill the disk either: ids have a
bounded length and the audit log rotates. The server log's own bounds (rotation, a
repeated traceback logged once with its count) are checked on the real logging setup.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import random
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from cw_client.shared.protocol import MAX_ID_CHARS, pack, request
from cw_server.service import logs
from cw_server.service.config import ServerConfig
from tests.live_server import LiveServer
from tests.service.wire import TASK, Episode, Raw, error_code, expect_error, new_id, raw_msgpack, server_answers

TMPFS_BYTES = 8 * 1024 * 1024
CHUNK = 32 * 1024  # a failed chunk leaves less than this free: less than the room audited ops need
AUDIT_MAX = 64 * 1024
MODALITIES = ["pointcloud", "force_torque"]
ARRAY_MAP_OPEN = bytes.fromhex("84a17601a26964a961622d6f70656e2d30a26f70a46f70656ea4626f647983a56474797065a33c6634"
                               "a573686170659100a464617461c400")  # issue 22, item 2


@contextmanager
def tmpfs(folder: Path, size: int) -> Iterator[Path]:
    """FOLDER as a tmpfs of SIZE bytes (needs root); the test is skipped where it cannot be mounted."""
    folder.mkdir(parents=True, exist_ok=True)
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                                 capture_output=True, text=True)
    except FileNotFoundError:
        pytest.skip("a full disk is made with a small tmpfs, and this machine has no mount command")
    if mounted.returncode != 0:
        pytest.skip(f"a full disk is made with a small tmpfs, and mounting one is not permitted here "
                    f"(run as root): {mounted.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def serve_on(state: Path, *extra: str) -> LiveServer:
    return LiveServer(state, "--log-file", str(state / "own.log"), "--log-max-bytes", "65536",
                      "--audit-max-bytes", str(AUDIT_MAX), "--upload-chunk-bytes", str(CHUNK), *extra)


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    with tmpfs(tmp_path_factory.mktemp("tmpfs"), TMPFS_BYTES) as state:
        server = serve_on(state).start(timeout_s=120)
        yield server
        server.stop()


def audit_files(state: Path) -> list[Path]:
    """audit.jsonl and its rotated files, oldest first."""
    return sorted(state.glob("audit.jsonl*"), key=lambda p: -int(p.suffix[1:]) if p.suffix != ".jsonl" else 0)


def audit_lines(state: Path) -> list[dict]:
    """Every line of every audit file, each asserted whole (JSON, newline-terminated)."""
    lines = []
    for path in audit_files(state):
        data = path.read_bytes()
        assert not data or data.endswith(b"\n"), f"{path.name} ends in a torn line: {data[-200:]!r}"
        lines += [json.loads(line) for line in data.splitlines()]
    return lines


def logged(state: Path) -> str:
    return "".join(p.read_text(errors="replace") for p in sorted(state.glob("own.log*")))


def no_stray_reply(raw: Raw) -> None:
    """A DEALER got exactly one reply per request: nothing more arrives."""
    assert raw.receive_frame(300) is None, "a request got a second reply"


def test_what_a_client_sends_cannot_fill_the_disk(live_server, bystander):
    state = live_server.state_dir
    huge = "x" * (8 * 1024 * 1024)
    before = sum(p.stat().st_size for p in audit_files(state)) + len(logged(state))
    with Raw(live_server.address, dealer=True) as raw:
        assert expect_error(raw.exchange(raw_msgpack({"v": 1, "id": huge, "op": "ping"})), "INVALID_ARGUMENT")
        assert "id" in expect_error(raw.call("ping", request_id="i" * (MAX_ID_CHARS + 1)), "INVALID_ARGUMENT")[
            "message"]
        assert raw.call("ping", request_id="i" * MAX_ID_CHARS)["ok"]
        for op, body, session in (("close", {}, huge), ("cancel", {"job": huge}, None),
                                  ("upload_abort", {"upload": huge}, None), ("publish", {"job": huge}, None)):
            reply = raw.exchange(pack(request(op, body, request_id=new_id(op), session=session)))
            assert str(MAX_ID_CHARS) in expect_error(reply, "INVALID_ARGUMENT")["message"], op
        assert expect_error(raw.exchange(ARRAY_MAP_OPEN), "INVALID_ARGUMENT")
        no_stray_reply(raw)
    after = sum(p.stat().st_size for p in audit_files(state)) + len(logged(state))
    assert after - before < 2048, f"refused requests wrote {after - before} bytes of audit and log"

    with Raw(live_server.address) as raw:  # audited requests beyond audit_max_bytes: the log rotates
        for _ in range(500):
            expect_error(raw.call("publish", {"job": f"j-{'0' * 100}"}), "NOT_FOUND")
    files = audit_files(state)
    assert [p.name for p in files][-2:] == ["audit.jsonl.1", "audit.jsonl"], files
    assert all(p.stat().st_size <= AUDIT_MAX for p in files), [p.stat().st_size for p in files]
    assert sum(line["op"] == "publish" and line["outcome"] == "NOT_FOUND" for line in audit_lines(state)) == 500
    bystander.check()


def upload_until_full(raw: Raw, data: bytes) -> tuple[str, int]:
    """Upload DATA (larger than the disk) chunk by chunk until the disk refuses one: the
    upload and the bytes acknowledged."""
    begun = raw.ok("upload_begin", {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    acknowledged = 0
    while True:
        reply = raw.call("upload_chunk", {"upload": begun["upload"], "offset": acknowledged,
                                          "data": data[acknowledged:acknowledged + CHUNK]})
        if not reply["ok"]:
            error = expect_error(reply, "RESOURCE_EXHAUSTED")
            assert error["retryable"] and "disk is full" in error["message"], error
            return begun["upload"], acknowledged
        assert reply["body"]["received"] == acknowledged + CHUNK
        acknowledged += CHUNK


def test_a_full_disk_is_a_typed_error_and_everything_works_once_space_is_freed(live_server, bystander):
    state = live_server.state_dir
    victim = Episode(live_server.address, pair=1)  # opened before the disk fills, closed while it is full
    data = random.Random(22).randbytes(2 * TMPFS_BYTES)
    with Raw(live_server.address, dealer=True) as raw:
        upload, acknowledged = upload_until_full(raw, data)
        part = state / "uploads" / f"{upload}.part"
        assert TMPFS_BYTES // 2 < acknowledged < TMPFS_BYTES
        assert part.read_bytes() == data[:acknowledged], "the upload file holds other bytes than acknowledged"
        again = raw.call("upload_chunk", {"upload": upload, "offset": acknowledged,
                                          "data": data[acknowledged:acknowledged + CHUNK]})
        expect_error(again, "RESOURCE_EXHAUSTED")
        assert part.stat().st_size == acknowledged
        expect_error(raw.call("upload_chunk", {"upload": upload, "offset": 0, "data": b"x"}), "FAILED_PRECONDITION")

        needing_room: dict[str, dict] = {
            "upload_begin": {"size": 10, "sha256": "0" * 64},
            "open": {"task": TASK, "offset": 12, "pair": 0},
            "run_begin": {"task": TASK, "modalities": MODALITIES, "name": "full"},
            "submit": {"upload": upload, "task": TASK},
            "publish": {"job": "j-000000000000"},
            "unpublish": {"job": "j-000000000000"},
        }
        for op, body in needing_room.items():
            error = expect_error(raw.call(op, body, timeout_ms=60_000), "RESOURCE_EXHAUSTED")
            assert error["retryable"] and "disk is full" in error["message"], (op, error)
        assert raw.ok("hello", {"protocol": "1.0"})["protocol"].startswith("1.")
        assert error_code(raw.call("job_status", {"job": "j-0"})) == "NOT_FOUND"
        victim.close()  # giving a session back still works on a full disk
        bystander.check()
        audit_lines(state)  # no torn line
        no_stray_reply(raw)

        assert raw.ok("upload_abort", {"upload": upload})["aborted"]  # frees the disk
        assert not part.exists()
        small = random.Random(23).randbytes(3 * CHUNK + 5)
        again_upload = raw.ok("upload_begin", {"size": len(small), "sha256": hashlib.sha256(small).hexdigest()})
        for offset in range(0, len(small), CHUNK):
            raw.ok("upload_chunk", {"upload": again_upload["upload"], "offset": offset,
                                    "data": small[offset:offset + CHUNK]})
        assert (state / "uploads" / f"{again_upload['upload']}.part").read_bytes() == small
        raw.ok("upload_abort", {"upload": again_upload["upload"]})
        no_stray_reply(raw)
    reopened = Episode(live_server.address, pair=2)
    reopened.step()
    reopened.close()
    bystander.check()
    ops = [(line["op"], line["outcome"]) for line in audit_lines(state)]
    assert ("upload_abort", "ok") in ops and ops[-1] == ("close", "ok"), ops[-6:]
    assert live_server.alive()


def fill(path: Path) -> None:
    """Write PATH until the disk holding it is full (the test's own bytes, not the server's)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        while True:
            os.write(fd, b"\0" * (1024 * 1024))
    except OSError:
        pass
    finally:
        os.close(fd)


def test_a_session_that_expires_on_a_full_disk_does_not_stop_the_server(tmp_path):
    with tmpfs(tmp_path / "tmpfs", TMPFS_BYTES) as state:
        server = serve_on(state, "--idle-timeout-s", "3").start(timeout_s=120)
        try:
            episode = Episode(server.address)
            fill(state / "filler")
            with Raw(server.address) as raw:  # refused, and audited until the audit file's last page is full
                for _ in range(60):
                    expect_error(raw.call("publish", {"job": "j-000000000000"}), "RESOURCE_EXHAUSTED")
                written = len(audit_lines(state))
                assert written < 60, "the disk took every audit line: it was not full"
                time.sleep(5.0)  # the session's lease runs out; the reaper's audit line meets the full disk
                assert error_code(raw.call("ping", session=episode.token)) == "NOT_FOUND"
            assert server.alive(), f"the server exited:\n{logged(state)[-3000:]}{server.log()[-3000:]}"
            assert server_answers(server.address)
            assert len(audit_lines(state)) == written  # the expiry's line is lost, not torn
            (state / "filler").unlink()
            Episode(server.address).close()
            assert [line["op"] for line in audit_lines(state)[-2:]] == ["open", "close"]
        finally:
            assert server.stop() == 0
        assert logged(state).endswith("\n")


@contextmanager
def server_logging(log_file: Path, max_bytes: int, backups: int) -> Iterator[logging.Logger]:
    """The server's logging setup (logs.configure) in this process, undone afterwards."""
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    logs.configure(ServerConfig(log_file=log_file, log_max_bytes=max_bytes, log_backups=backups))
    try:
        yield logging.getLogger("cw_server.service")
    finally:
        for handler in root.handlers:
            handler.close()
        root.handlers[:], root.level = saved[0], saved[1]


def fail(value: str) -> None:
    raise ValueError(value)


def test_a_repeated_traceback_is_logged_once_with_its_count(tmp_path):
    log_file = tmp_path / "server.log"
    with server_logging(log_file, 1024 * 1024, 1) as log:
        for n in range(1000):
            try:
                fail(f"bad value {n}")
            except ValueError:
                log.exception("op %s failed", "step")
        try:
            fail("x" * 100_000)
        except ValueError:
            log.exception("another failure")
    text = log_file.read_text()
    assert text.count("Traceback (most recent call last)") == 2, text[:3000]
    assert [f"{n} times now" in text for n in (10, 100, 1000)] == [True] * 3
    assert text.count("times now") == 3
    assert len(text) < 2 * logs.MAX_RECORD_CHARS + 4096, len(text)  # the 100 kB message was cut


def test_the_server_log_rotates_at_its_size(tmp_path):
    log_file = tmp_path / "server.log"
    with server_logging(log_file, 8192, 2) as log:
        for n in range(2000):
            log.info("line %d %s", n, "y" * 100)
    files = sorted(tmp_path.glob("server.log*"))
    assert [p.name for p in files] == ["server.log", "server.log.1", "server.log.2"]
    assert all(0 < p.stat().st_size <= 8192 and p.read_bytes().endswith(b"\n") for p in files)
    assert "line 1999 " in log_file.read_text()
