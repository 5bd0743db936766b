"""Retries stay safe between clients (issue 22, item 3), over real sockets.

- Another client's flood never evicts a victim's replies: its retried `step` is the cached
  reply (t stays 1) and its retried `upload_begin` the same upload.
- A reply the victim's own traffic evicted answers its retry with REPLY_EVICTED, without
  running it again.
- The cache counts its real memory (tracemalloc), within a small factor.
- A client that never reads its replies pins at most its bound of them in the server.
"""
from __future__ import annotations

import gc
import hashlib
import secrets
import threading
import time
import tracemalloc

import pytest
import zmq

from cw_client.shared.errors import ReplyEvicted, error_from_wire
from cw_client.shared.modalities import ALL_MODALITIES, FRONT, POINTCLOUD, WRIST
from cw_client.shared.protocol import pack, reply_ok, request, unpack
from cw_server.service.config import ServerConfig
from cw_server.service.replies import SESSION_REPLIES, CacheFull, ReplyCache, fingerprint
from cw_server.service.server import Server
from tests.live_server import LiveServer, free_port
from tests.service.conftest import Bystander
from tests.service.wire import ZERO, Episode, expect_error, wait_until

pytestmark = pytest.mark.timeout(300)

CACHE_BYTES = 1_200_000  # all clients; an image reset reply is about 400 kB (wrist + front), a step 25 kB
CLIENT_BYTES = 500_000  # each client's quota
IMAGES = [WRIST, FRONT, POINTCLOUD]


@pytest.fixture(scope="module")
def small_cache(tmp_path_factory):
    server = LiveServer(tmp_path_factory.mktemp("state"), "--reply-cache-bytes", str(CACHE_BYTES),
                        "--reply-cache-client-bytes", str(CLIENT_BYTES)).start()
    yield server
    server.stop()


def test_another_clients_flood_never_evicts_a_victims_replies(small_cache):
    bystander = Bystander(small_cache)
    victim = Episode(small_cache.address, modalities=[POINTCLOUD])
    attackers = [Episode(small_cache.address, modalities=IMAGES, pair=k + 1) for k in range(3)]
    try:
        victim.reset()
        step = victim.call("step", {"action": ZERO}, request_id="victim-step")
        assert step["ok"] and step["body"]["t"] == 1
        size, digest = 1000, hashlib.sha256(b"x" * 1000).hexdigest()
        begun = victim.raw.call("upload_begin", {"size": size, "sha256": digest}, request_id="victim-upload")
        assert begun["ok"]
        pushed = 0
        for _ in range(4):  # 3 clients x 4 resets x 400 kB: 4 times the whole cache, 3 clients' quotas at once
            for attacker in attackers:
                reply = attacker.raw.call("reset", session=attacker.token)
                assert reply["ok"]
                pushed += len(pack(reply))
        assert pushed > 4 * CACHE_BYTES
        again = victim.call("step", {"action": ZERO}, request_id="victim-step")
        assert pack(again) == pack(step) and victim.server_t() == 1  # the cached reply: no second step
        retried = victim.raw.call("upload_begin", {"size": size, "sha256": digest}, request_id="victim-upload")
        assert retried == begun  # the same upload, not a second one
        bystander.check()
    finally:
        for episode in (victim, *attackers):
            episode.close()
        bystander.episode.raw.close()


def test_a_reply_evicted_by_the_clients_own_traffic_is_refused_not_run_again(small_cache):
    """By count here (16 replies per session); by bytes in test_reply_cache_bound.py."""
    victim = Episode(small_cache.address, modalities=[POINTCLOUD])
    try:
        victim.reset()
        first = victim.call("step", {"action": ZERO}, request_id="own-step")
        assert first["ok"] and first["body"]["t"] == 1
        for k in range(SESSION_REPLIES):  # the session's own requests push its step out
            assert victim.call("ping", request_id=f"own-ping-{k}")["ok"]
        error = expect_error(victim.call("step", {"action": ZERO}, request_id="own-step"), "REPLY_EVICTED")
        assert not error["retryable"] and "not run again" in error["message"]
        assert victim.server_t() == 1  # the retry changed nothing
        newest = victim.call("ping", request_id=f"own-ping-{SESSION_REPLIES - 1}")
        assert newest["ok"] and newest["body"]["session"]["t"] == 1  # still a cached answer
        with pytest.raises(ReplyEvicted, match="not run again"):  # and the client raises it typed
            raise error_from_wire(error)
    finally:
        victim.close()


def test_the_cache_counts_its_real_memory():
    """Bounded and filled past its bound (evictions, evicted ids, several clients and
    sessions), the cache's counted bytes are within a factor of 1.5 of what tracemalloc
    measures it holds. Before issue 22 the count was 47 bytes per entry for 618 real."""
    prefix = secrets.token_hex(8)
    gc.collect()
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        cache = ReplyCache(max_bytes=4_000_000, client_bytes=150_000)
        digest = fingerprint("step", {"action": ZERO})
        refused = 0
        for c in range(30):  # 30 quotas of 150 kB: more than the bound, so the last clients squeeze in
            client = b"cw-" + secrets.token_bytes(12)
            tables = [f"c:{client.hex()}"] + [f"s-{secrets.token_hex(12)}" for _ in range(3)]
            try:
                for i in range(1500):
                    table = tables[i % 4]
                    request_id = f"{prefix}-{c}-{i}"
                    entry = cache.begin(table, request_id, digest, session=table.startswith("s-"), client=client)
                    cache.store(entry, pack(reply_ok(request_id, {"t": i, "blob": b"x" * (i % 7 * 300)})))
            except CacheFull:
                refused += 1
                continue
            cache.retire_session(tables[3])
        gc.collect()
        measured = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert refused and cache.bytes <= 4_000_000 * 1.01
    assert measured / 1.5 <= cache.bytes <= measured * 1.5, (cache.bytes, measured)


# --- a client that never reads ----------------------------------------------------------

UNREAD_BYTES = 1_000_000
QUOTA_BYTES = 1_000_000
SENT = 16  # sessions queue at most 16 requests (sessions.MAX_QUEUED)
LATE = 8  # 16 + 8 steps and the first: within the session's budget of 30


class InProcess:
    """The server's loop in a thread of this process, so that tracemalloc sees what it holds
    (built in that thread too: its result store is SQLite)."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        self.stop = False
        self.ready = threading.Event()
        self.failed: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            server = Server(self.config)
        except BaseException as error:  # pragma: no cover - reported by __enter__
            self.failed = error
            self.ready.set()
            raise
        server.sessions.refill_spares()
        server.validators.start()
        self.ready.set()
        try:
            while not self.stop:
                server._poll_once()
        finally:
            server.shutdown()

    def __enter__(self) -> InProcess:
        self.thread.start()
        assert self.ready.wait(120) and self.failed is None, self.failed
        return self

    def __exit__(self, *exc) -> None:
        self.stop = True
        self.thread.join(60)


def test_a_client_that_never_reads_pins_at_most_its_bound(tmp_path):
    address = f"tcp://127.0.0.1:{free_port()}"
    config = ServerConfig(bind=address, state_dir=tmp_path / "state", max_unread_reply_bytes=UNREAD_BYTES,
                          reply_cache_client_bytes=QUOTA_BYTES, spare_workers=1)
    with InProcess(config):
        attacker = Episode(address, offset=24, modalities=list(ALL_MODALITIES))  # a budget of 30 steps
        reply_bytes = len(pack(attacker.step()))
        assert reply_bytes > 1_000_000
        # A DEALER that never reads: its ZeroMQ takes one message and its kernel a little,
        # so the server's ZeroMQ holds whatever the server sends it beyond that.
        reader = zmq.Context.instance().socket(zmq.DEALER)
        for option, value in ((zmq.RCVHWM, 1), (zmq.RCVBUF, 64 * 1024), (zmq.LINGER, 0)):
            reader.setsockopt(option, value)
        reader.connect(address)
        gc.collect()
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            for k in range(SENT):
                message = request("step", {"action": ZERO}, request_id=f"unread-{k}", session=attacker.token)
                reader.send_multipart([b"", pack(message)])
            wait_until(lambda: attacker.server_t() == SENT + 1, 240, "the unread steps to be played")
            gc.collect()
            pinned = tracemalloc.get_traced_memory()[0] - before
        finally:
            tracemalloc.stop()
        # Unbounded, the replies the kernel's buffers cannot take stayed in the server until the
        # client read or left (21 MB of 16 x 1.5 MB here); now at most its bound, the reply that
        # crossed it and its client's cache quota (1.5 MB here).
        assert pinned < UNREAD_BYTES + reply_bytes + QUOTA_BYTES + 500_000, (pinned, reply_bytes)
        # Whatever the kernel's buffers still take is not the server's to bound; once ZeroMQ
        # holds the bound, requests are refused and run nothing. More late requests than
        # the buffers can take replies for (here 4 MB sending, 64 kB receiving) meet that.
        late = [f"unread-late-{k}" for k in range(LATE)]
        for request_id in late:  # one at a time (a pause, not a condition: either outcome is checked)
            reader.send_multipart([b"", pack(request("step", {"action": ZERO}, request_id=request_id,
                                                     session=attacker.token))])
            time.sleep(0.5)
        got = _drain(reader)
        ids = [reply["id"] for reply in got]
        refused = [reply["id"] for reply in got if not reply["ok"]]
        assert refused and all(reply["error"]["code"] == "RESOURCE_EXHAUSTED" for reply in got if not reply["ok"])
        assert set(refused) <= set(late), ids
        assert attacker.server_t() == SENT + 1 + LATE - len(refused)  # a refused request ran nothing
        delivered = [i for i in ids if not i.startswith("unread-late")]
        assert 1 <= len(delivered) < SENT and delivered == [f"unread-{k}" for k in range(len(delivered))], ids
        assert ids == delivered + [i for i in ids if i.startswith("unread-late")]  # in the order sent
        # A withheld reply's retry is its cached answer, or REPLY_EVICTED: never a second step.
        message = request("step", {"action": ZERO}, request_id=f"unread-{SENT - 1}", session=attacker.token)
        reader.send_multipart([b"", pack(message)])
        (retried,) = _drain(reader)
        assert retried["ok"] or retried["error"]["code"] == "REPLY_EVICTED", retried
        assert attacker.server_t() == SENT + 1 + LATE - len(refused)
        reader.close(0)
        attacker.sync()
        attacker.step()  # the session and the server go on
        attacker.close()


def _drain(socket: zmq.Socket, quiet_ms: int = 3000) -> list[dict]:
    got = []
    while socket.poll(quiet_ms):
        got.append(unpack(socket.recv_multipart()[-1]))
    return got
