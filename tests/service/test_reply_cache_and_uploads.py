"""The server's bookkeeping without sockets: reply cache and chunked uploads."""
from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest

from cw_client.errors import FailedPrecondition, InvalidArgument, NotFound, ResourceExhausted
from cw_server.service.replies import ENDED_SESSIONS, SESSION_REPLIES, ReplyCache, fingerprint
from cw_server.service.uploads import UploadStore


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
    entry = cache.begin("s", "r1", digest)
    entry.frame = b"reply"
    assert cache.lookup("s", "r1", digest).frame == b"reply"
    with pytest.raises(InvalidArgument, match="already used"):
        cache.lookup("s", "r1", fingerprint("step", {"action": [1.0]}))
    assert cache.lookup("other", "r1", digest) is None  # ids are per session


def test_eviction_keeps_the_latest_replies_and_never_an_entry_in_flight():
    cache = ReplyCache()
    first = cache.begin("s", 0, b"d0")  # stays in flight
    for i in range(1, SESSION_REPLIES + 5):
        cache.begin("s", i, b"d%d" % i).frame = b"x"
    assert cache.lookup("s", 0, b"d0") is first
    first.frame = b"done"
    cache.begin("s", "next", b"dn").frame = b"x"
    assert cache.lookup("s", 0, b"d0") is None
    assert cache.lookup("s", SESSION_REPLIES + 4, b"d%d" % (SESSION_REPLIES + 4)) is not None
    cache.retire_session("s")
    assert cache.lookup("s", "next", b"dn") is not None  # a retried close still finds its reply
    for i in range(ENDED_SESSIONS):
        cache.retire_session(f"later-{i}")
    assert cache.lookup("s", "next", b"dn") is None


def test_uploads_check_every_chunk_and_a_failed_one_stores_nothing(tmp_path):
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "u-stale.part").write_bytes(b"left by a crash")
    store = UploadStore(tmp_path / "u", max_bytes=100, chunk_bytes=4)
    assert not (tmp_path / "u" / "u-stale.part").exists()
    data = b"0123456789"
    upload = store.begin({"size": len(data), "sha256": hashlib.sha256(data).hexdigest()})["upload"]
    assert store.chunk({"upload": upload, "offset": 0, "data": data[:4]})["received"] == 4
    for bad, error in (({"offset": 0, "data": data[4:8]}, FailedPrecondition),  # a replayed offset
                       ({"offset": 4, "data": data[4:9]}, InvalidArgument),  # over the chunk size
                       ({"offset": 4, "data": "text"}, InvalidArgument)):
        with pytest.raises(error):
            store.chunk({"upload": upload, **bad})
    assert store.uploads[upload].path.read_bytes() == data[:4]
    with pytest.raises(FailedPrecondition, match="incomplete"):
        store.verify(upload)
    store.chunk({"upload": upload, "offset": 4, "data": data[4:8]})
    store.chunk({"upload": upload, "offset": 8, "data": data[8:]})
    store.take(store.verify(upload).id, tmp_path / "job" / "checkpoint.tar")
    assert (tmp_path / "job" / "checkpoint.tar").read_bytes() == data
    with pytest.raises(NotFound):
        store.get(upload)


def test_uploads_refuse_bad_announcements_and_wrong_hashes_and_expire(tmp_path):
    store = UploadStore(tmp_path, max_bytes=100, chunk_bytes=64)
    with pytest.raises(ResourceExhausted):
        store.begin({"size": 101, "sha256": "0" * 64})
    for body in ({"size": 0, "sha256": "0" * 64}, {"size": 5, "sha256": "xyz"}, {"size": True, "sha256": "0" * 64}):
        with pytest.raises(InvalidArgument):
            store.begin(body)
    upload = store.begin({"size": 3, "sha256": "0" * 64})["upload"]
    store.chunk({"upload": upload, "offset": 0, "data": b"abc"})
    with pytest.raises(FailedPrecondition, match="sha256"):
        store.verify(upload)
    path = store.uploads[upload].path
    store.uploads[upload].touched = time.monotonic() - 10
    store.reap(idle_s=5)
    assert not path.exists() and upload not in store.uploads
