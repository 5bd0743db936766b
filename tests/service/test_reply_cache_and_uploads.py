"""The server's bookkeeping without sockets: reply cache and chunked uploads."""
from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest

from cw_client.shared.errors import FailedPrecondition, InvalidArgument, NotFound, ReplyEvicted, ResourceExhausted
from cw_server.service.access import Caller
from cw_server.service.replies import (
    CLIENT_REPLIES,
    ENDED_SESSIONS,
    SESSION_REPLIES,
    CacheFull,
    ReplyCache,
    fingerprint,
)
from cw_server.service.uploads import UploadStore

ALICE = Caller(user="alice", admin=False, client=b"alice")
BOB = Caller(user="bob", admin=False, client=b"bob")
ADMIN = Caller(user="root", admin=True, client=b"root")


def test_fingerprint_ignores_key_order_but_not_values():
    a = fingerprint("step", {"action": np.zeros(6, np.float32), "x": {"b": 1, "a": 2}})
    b = fingerprint("step", {"x": {"a": 2, "b": 1}, "action": np.zeros(6, np.float32)})
    assert a == b
    assert a != fingerprint("step", {"action": np.ones(6, np.float32), "x": {"a": 2, "b": 1}})
    assert a != fingerprint("reset", {"action": np.zeros(6, np.float32), "x": {"a": 2, "b": 1}})


def test_a_reused_id_for_another_request_is_refused_and_an_identical_one_found():
    cache = ReplyCache()
    digest = fingerprint("step", {"action": [0.0]})
    assert cache.lookup("s", "r1", digest) is None
    entry = cache.begin("s", "r1", digest, session=True, client=b"a")
    cache.store(entry, b"reply")
    assert cache.lookup("s", "r1", digest).frame == b"reply"
    with pytest.raises(InvalidArgument, match="already used"):
        cache.lookup("s", "r1", fingerprint("step", {"action": [1.0]}))
    assert cache.lookup("other", "r1", digest) is None  # ids are per table (session or client)


def test_eviction_keeps_the_latest_replies_and_never_an_entry_in_flight():
    cache = ReplyCache()
    first = cache.begin("s", 0, b"d0", session=True, client=b"a")  # stays in flight
    for i in range(1, SESSION_REPLIES + 5):
        cache.store(cache.begin("s", i, b"d%d" % i, session=True, client=b"a"), b"x")
    assert cache.lookup("s", 0, b"d0") is first
    cache.store(first, b"done")
    cache.store(cache.begin("s", "next", b"dn", session=True, client=b"a"), b"x")
    with pytest.raises(ReplyEvicted):  # evicted by the count: its retry is refused, never run again
        cache.lookup("s", 0, b"d0")
    assert cache.lookup("s", SESSION_REPLIES + 4, b"d%d" % (SESSION_REPLIES + 4)) is not None
    cache.retire_session("s")
    assert cache.lookup("s", "next", b"dn") is not None  # a retried close still finds its reply
    assert cache.lookup("s", SESSION_REPLIES + 4, b"d%d" % (SESSION_REPLIES + 4)) is None  # only the last is kept
    for i in range(ENDED_SESSIONS):  # the client's later ended sessions push its oldest out
        cache.store(cache.begin(f"later-{i}", 0, b"d", session=True, client=b"a"), b"x")
        cache.retire_session(f"later-{i}")
    assert cache.owner("s") == (False, None) and cache.lookup("s", "next", b"dn") is None


def test_a_clients_quota_evicts_its_own_oldest_replies_and_the_bound_holds():
    cache = ReplyCache(max_bytes=100_000, client_bytes=20_000)
    for i in range(10):  # one session's replies within its client's quota, the newest always kept
        cache.store(cache.begin("s", i, b"d", session=True, client=b"a"), b"x" * 6_000)
    assert cache.lookup("s", 9, b"d") is not None and cache.lookup("s", 8, b"d") is not None
    with pytest.raises(ReplyEvicted):
        cache.lookup("s", 0, b"d")
    assert cache.bytes <= 20_000
    admitted = 0
    for c in range(20):  # more clients: the bound holds, nobody evicts another's replies, and
        try:  # once active clients fill it, a new one is not admitted
            for i in range(3):
                cache.store(cache.begin(f"t{c}", i, b"d", session=True, client=b"c%d" % c), b"x" * 6_000)
            admitted += 1
        except CacheFull:
            pass
        assert cache.bytes <= 100_000 + 6_000
    assert 4 <= admitted < 20
    assert cache.lookup("s", 9, b"d") is not None  # client a's newest reply stayed
    for c in range(4):
        assert cache.lookup(f"t{c}", 2, b"d") is not None
    for c in range(admitted):  # a client squeezed by the full cache evicts its own: refused, never run again
        for i in range(3):
            try:
                assert cache.lookup(f"t{c}", i, b"d") is not None
            except ReplyEvicted:
                pass
    assert cache.bytes == sum(client.bytes for client in cache._clients.values())


def test_one_clients_requests_never_evict_anothers():
    cache = ReplyCache(max_bytes=64 * 1024, client_bytes=64 * 1024)
    victim = cache.begin("c:victim", 1, b"chunk", session=False, client=b"victim")
    cache.store(victim, b"upload_chunk reply")
    for i in range(CLIENT_REPLIES + 100):
        cache.store(cache.begin("c:attacker", i, b"ping", session=False, client=b"attacker"), b"p" * 1000)
    assert cache.lookup("c:victim", 1, b"chunk") is victim
    assert cache.bytes <= 64 * 1024 + 4096  # the bound, but for the ids of evicted replies it never forgets


def test_a_new_client_is_refused_while_active_clients_fill_the_cache_and_admitted_once_they_idle():
    now = [0.0]
    cache = ReplyCache(max_bytes=64 * 1024, client_bytes=64 * 1024, idle_s=10.0, clock=lambda: now[0])
    cache.store(cache.begin("c:a", 1, b"d", session=False, client=b"a"), b"x" * 63_000)
    with pytest.raises(CacheFull) as full:
        cache.begin("c:b", 1, b"d", session=False, client=b"b")
    assert full.value.retry_after_s == 10.0
    now[0] = 11.0  # a is idle: its replies go to make room
    cache.begin("c:b", 1, b"d", session=False, client=b"b")
    assert cache.owner("c:a") == (False, None)


def test_uploads_check_every_chunk_and_a_failed_one_stores_nothing(tmp_path):
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "u-stale.part").write_bytes(b"left by a crash")
    store = UploadStore(tmp_path / "u", max_bytes=100, chunk_bytes=4)
    assert not (tmp_path / "u" / "u-stale.part").exists()
    data = b"0123456789"
    upload = store.begin({"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}, ALICE)["upload"]
    assert store.chunk(upload, {"offset": 0, "data": data[:4]}, ALICE)["received"] == 4
    for bad, error in (({"offset": 0, "data": data[4:8]}, FailedPrecondition),  # a replayed offset
                       ({"offset": 4, "data": data[4:9]}, InvalidArgument),  # over the chunk size
                       ({"offset": 4, "data": "text"}, InvalidArgument)):
        with pytest.raises(error):
            store.chunk(upload, bad, ALICE)
    assert store.uploads[upload].path.read_bytes() == data[:4]
    with pytest.raises(FailedPrecondition, match="incomplete"):
        store.verify(upload, ALICE)
    store.chunk(upload, {"offset": 4, "data": data[4:8]}, ALICE)
    store.chunk(upload, {"offset": 8, "data": data[8:]}, ALICE)
    store.take(store.verify(upload, ALICE).id, tmp_path / "job" / "checkpoint.tar")
    assert (tmp_path / "job" / "checkpoint.tar").read_bytes() == data
    with pytest.raises(NotFound):
        store.get(upload, ALICE)


def test_uploads_refuse_bad_announcements_and_wrong_hashes_and_expire(tmp_path):
    store = UploadStore(tmp_path, max_bytes=100, chunk_bytes=64)
    with pytest.raises(ResourceExhausted):
        store.begin({"size": 101, "sha256": "0" * 64}, ALICE)
    for body in ({"size": 0, "sha256": "0" * 64}, {"size": 5, "sha256": "xyz"}, {"size": True, "sha256": "0" * 64}):
        with pytest.raises(InvalidArgument):
            store.begin(body, ALICE)
    upload = store.begin({"size": 3, "sha256": "0" * 64}, ALICE)["upload"]
    store.chunk(upload, {"offset": 0, "data": b"abc"}, ALICE)
    with pytest.raises(FailedPrecondition, match="sha256"):
        store.verify(upload, ALICE)
    path = store.uploads[upload].path
    store.uploads[upload].touched = time.monotonic() - 10
    store.reap(idle_s=5)
    assert not path.exists() and upload not in store.uploads


def test_an_upload_is_its_owners_and_an_abort_frees_its_slot_at_once(tmp_path):
    store = UploadStore(tmp_path, max_bytes=100, chunk_bytes=64, max_uploads=1)
    upload = store.begin({"size": 3, "sha256": "0" * 64}, ALICE)["upload"]
    with pytest.raises(ResourceExhausted):
        store.begin({"size": 3, "sha256": "0" * 64}, BOB)
    for op in (lambda: store.chunk(upload, {"offset": 0, "data": b"abc"}, BOB), lambda: store.abort(upload, BOB)):
        with pytest.raises(NotFound):  # as if it did not exist
            op()
    assert store.get(upload, ADMIN).owner == "alice"
    path = store.uploads[upload].path
    assert store.abort(upload, ALICE) == {"upload": upload, "aborted": True}
    assert not path.exists()
    store.begin({"size": 3, "sha256": "0" * 64}, BOB)  # the slot is free again
