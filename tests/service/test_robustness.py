"""A real server on loopback against broken, hostile and concurrent clients.

Every case asserts the typed error code of its reply (or a clean recovery), that the
server still answers a fresh socket, and that a bystander session opened on another
socket is untouched: its t is what it was and its next step advances t by exactly one.
Messages are built by hand (raw pyzmq + msgpack + cw_client.shared.protocol), because a client
library refuses to send most of them. Failure and restart cases that need a server of
their own are in test_failures.py and test_job_durability.py.
"""
from __future__ import annotations

import hashlib
import pickle
import random
import threading
import time

import msgpack
import numpy as np
import pytest

from cw_client.shared.checkpoint_archive import canonical_tar
from cw_client.shared.protocol import MAX_MESSAGE_BYTES, pack, request, unpack
from cw_server.service.replies import SESSION_REPLIES
from tests.service.wire import (
    BUDGET,
    OFFSET,
    REFERENCE,
    TASK,
    ZERO,
    Episode,
    Raw,
    expect_error,
    new_id,
    raw_msgpack,
    reference_tar,
    upload,
)

pytestmark = pytest.mark.timeout(240)


def hello_frame(**envelope) -> bytes:
    message = {"v": 1, "id": "h-1", "op": "hello", "body": {}}
    message.update(envelope)
    return raw_msgpack({k: v for k, v in message.items() if v is not DROP})


DROP = object()  # marks an envelope field left out
GOOD = raw_msgpack({"v": 1, "id": "h-1", "op": "hello", "body": {}})
DEEP_BUT_LEGAL = 0
for _ in range(40):
    DEEP_BUT_LEGAL = [DEEP_BUT_LEGAL]


@pytest.fixture(scope="module")
def episode(live_server):
    """The session the action and reply-cache cases act on (pair 0)."""
    session = Episode(live_server.address, pair=0)
    session.reset()
    yield session
    session.raw.close()


def exchange(address: str, frame: bytes) -> dict:
    with Raw(address) as raw:
        return raw.exchange(frame)


# --- frames that are not a request -------------------------------------------------------

NOT_REQUESTS = [
    pytest.param(b"\xc1\xc1 garbage \xff\x00", "INVALID_ARGUMENT", None, id="garbage-bytes"),
    pytest.param(bytes(random.Random(7).randrange(256) for _ in range(4096)), "INVALID_ARGUMENT", None,
                 id="random-bytes"),
    pytest.param(b"", "INVALID_ARGUMENT", None, id="empty-frame"),
    pytest.param(GOOD[:-3], "INVALID_ARGUMENT", None, id="truncated-msgpack"),
    pytest.param(GOOD[:1], "INVALID_ARGUMENT", None, id="truncated-to-the-map-header"),
    pytest.param(pack(request("step", {"action": np.zeros(6, np.float32)}, request_id="s-1", session="s-x"))[:-10],
                 "INVALID_ARGUMENT", None, id="truncated-inside-an-array"),
    pytest.param(GOOD + b"\x00", "INVALID_ARGUMENT", None, id="trailing-byte"),
    pytest.param(GOOD + GOOD, "INVALID_ARGUMENT", None, id="two-messages-in-one-frame"),
    pytest.param(raw_msgpack({"v": 1, "id": "e-1", "op": "hello", "body": {"client": msgpack.ExtType(42, b"x")}}),
                 "INVALID_ARGUMENT", None, id="extension-type-in-body"),
    pytest.param(raw_msgpack(msgpack.ExtType(1, b"\x00" * 8)), "INVALID_ARGUMENT", None, id="extension-type-message"),
    pytest.param(raw_msgpack(["v", 1, "id", "x", "op", "hello"]), "INVALID_ARGUMENT", None, id="array-not-map"),
    pytest.param(raw_msgpack(7), "INVALID_ARGUMENT", None, id="int-not-map"),
    pytest.param(raw_msgpack("hello"), "INVALID_ARGUMENT", None, id="str-not-map"),
    pytest.param(raw_msgpack(None), "INVALID_ARGUMENT", None, id="nil-not-map"),
    pytest.param(raw_msgpack(b"\x81\xa1v\x01"), "INVALID_ARGUMENT", None, id="bin-not-map"),
    pytest.param(raw_msgpack({1: 1, "id": "k-1", "op": "hello"}), "INVALID_ARGUMENT", None, id="int-map-key"),
    pytest.param(raw_msgpack({b"v": 1, b"id": "k-2", b"op": "hello"}), "INVALID_ARGUMENT", None, id="bin-map-keys"),
]


@pytest.mark.parametrize("frame, code, reply_id", NOT_REQUESTS)
def test_a_frame_that_is_no_request_gets_invalid_argument(live_server, bystander, frame, code, reply_id):
    reply = exchange(live_server.address, frame)
    expect_error(reply, code)
    assert reply["id"] == reply_id
    bystander.check()


# --- envelopes ---------------------------------------------------------------------------

ENVELOPES = [
    # field types
    pytest.param({"v": "1"}, "INVALID_ARGUMENT", "h-1", id="v-as-string"),
    pytest.param({"v": 1.0}, "INVALID_ARGUMENT", "h-1", id="v-as-float"),
    pytest.param({"v": True}, "INVALID_ARGUMENT", "h-1", id="v-as-bool"),
    pytest.param({"v": None}, "INVALID_ARGUMENT", "h-1", id="v-nil"),
    pytest.param({"id": 1.5}, "INVALID_ARGUMENT", None, id="id-as-float"),
    pytest.param({"id": None}, "INVALID_ARGUMENT", None, id="id-nil"),
    pytest.param({"id": ["a"]}, "INVALID_ARGUMENT", None, id="id-as-list"),
    pytest.param({"id": ""}, "INVALID_ARGUMENT", "", id="id-empty"),
    pytest.param({"id": "x" * 129}, "INVALID_ARGUMENT", "x" * 129, id="id-129-chars"),
    pytest.param({"op": 5}, "INVALID_ARGUMENT", "h-1", id="op-as-int"),
    pytest.param({"op": None}, "INVALID_ARGUMENT", "h-1", id="op-nil"),
    pytest.param({"session": 5}, "INVALID_ARGUMENT", "h-1", id="session-as-int"),
    pytest.param({"body": ["a"]}, "INVALID_ARGUMENT", "h-1", id="body-as-list"),
    pytest.param({"body": "{}"}, "INVALID_ARGUMENT", "h-1", id="body-as-string"),
    pytest.param({"body": None}, "INVALID_ARGUMENT", "h-1", id="body-nil"),
    # missing and unknown fields
    pytest.param({"v": DROP}, "INVALID_ARGUMENT", "h-1", id="missing-v"),
    pytest.param({"id": DROP}, "INVALID_ARGUMENT", None, id="missing-id"),
    pytest.param({"op": DROP}, "INVALID_ARGUMENT", "h-1", id="missing-op"),
    pytest.param({"extra": 1}, "INVALID_ARGUMENT", "h-1", id="unknown-envelope-field"),
    pytest.param({"ok": True}, "INVALID_ARGUMENT", "h-1", id="reply-field-in-request"),
    # versions and ops
    pytest.param({"v": 2}, "FAILED_PRECONDITION", "h-1", id="v-2"),
    pytest.param({"v": 0}, "FAILED_PRECONDITION", "h-1", id="v-0"),
    pytest.param({"v": 2, "op": "no_such_op"}, "FAILED_PRECONDITION", "h-1", id="v-2-checked-before-op"),
    pytest.param({"body": {"protocol": "2.0"}}, "FAILED_PRECONDITION", "h-1", id="hello-protocol-2.0"),
    pytest.param({"body": {"protocol": "0.9"}}, "FAILED_PRECONDITION", "h-1", id="hello-protocol-0.9"),
    pytest.param({"body": {"protocol": 1}}, "INVALID_ARGUMENT", "h-1", id="hello-protocol-as-int"),
    pytest.param({"op": "no_such_op"}, "UNIMPLEMENTED", "h-1", id="unknown-op"),
    pytest.param({"op": ""}, "UNIMPLEMENTED", "h-1", id="empty-op"),
    pytest.param({"op": "HELLO"}, "UNIMPLEMENTED", "h-1", id="op-is-case-sensitive"),
]


@pytest.mark.parametrize("fields, code, reply_id", ENVELOPES)
def test_a_malformed_envelope_gets_its_typed_error(live_server, bystander, fields, code, reply_id):
    fields = {"id": new_id("env"), **fields} if "id" not in fields else fields
    reply = exchange(live_server.address, hello_frame(**fields))
    expect_error(reply, code)
    expected_id = fields["id"] if reply_id == "h-1" else reply_id
    assert reply["id"] == expected_id
    bystander.check()


@pytest.mark.parametrize("fields", [
    pytest.param({"body": DROP}, id="body-left-out"),
    pytest.param({"body": {"protocol": "1.7", "client": "x"}}, id="protocol-1.7"),
    pytest.param({"id": 2**63 + 5}, id="id-uint64"),
    pytest.param({"id": -3}, id="id-negative-int"),
    pytest.param({"id": "é" * 128}, id="id-128-unicode-chars"),
])
def test_well_formed_edge_envelopes_are_served(live_server, bystander, fields):
    fields = {"id": new_id("edge"), **fields}
    reply = exchange(live_server.address, hello_frame(**fields))
    assert reply["ok"] is True, reply.get("error")
    assert reply["id"] == fields["id"] and reply["body"]["protocol"] == "1.0"
    bystander.check()


def test_a_40_deep_value_is_decoded_and_judged_by_its_op(live_server, bystander):
    """Nesting within the limit passes the decoder: the refusal is hello's own (client must be a string)."""
    reply = exchange(live_server.address, hello_frame(id=new_id("deep"), body={"client": DEEP_BUT_LEGAL}))
    assert "client must be a string" in expect_error(reply, "INVALID_ARGUMENT")["message"]
    bystander.check()


def test_a_timestamp_extension_is_refused(live_server, bystander):
    frame = raw_msgpack({"v": 1, "id": new_id("ts"), "op": "hello", "body": {"client": msgpack.Timestamp(1, 0)}})
    try:
        expect_error(exchange(live_server.address, frame), "INVALID_ARGUMENT")
    finally:
        bystander.check()


def test_the_error_reply_echoes_the_request_and_is_not_retryable(live_server, bystander):
    request_id = new_id("echo")
    reply = exchange(live_server.address, hello_frame(id=request_id, op="no_such_op"))
    assert set(reply) == {"v", "id", "ok", "error"}
    assert reply["error"]["retryable"] is False and "no_such_op" in reply["error"]["message"]
    assert reply["id"] == request_id
    bystander.check()


# --- framing: several frames, DEALER sockets, an oversized frame -------------------------

def test_a_multi_frame_request_is_refused(live_server, bystander):
    with Raw(live_server.address) as raw:
        raw.send_frames([GOOD, GOOD])
        expect_error(unpack(raw.receive_frame()), "INVALID_ARGUMENT")
        raw.send_frames([GOOD, b""])  # the REQ socket is usable again after its reply
        expect_error(unpack(raw.receive_frame()), "INVALID_ARGUMENT")
    bystander.check()


def test_dealer_framing(live_server, bystander):
    with Raw(live_server.address, dealer=True) as raw:
        raw.send_frames([])  # a delimiter and no message
        reply = unpack(raw.receive_frame())
        expect_error(reply, "INVALID_ARGUMENT")
        assert reply["id"] is None and "got 0" in reply["error"]["message"]
        raw.send_frames([GOOD, GOOD, GOOD])
        expect_error(unpack(raw.receive_frame()), "INVALID_ARGUMENT")
        raw.send_frames([GOOD])  # delimiter + one message: served as from REQ
        assert unpack(raw.receive_frame())["ok"] is True
    bystander.check()


def test_a_frame_over_the_size_limit_is_dropped_and_the_server_lives_on(live_server, bystander):
    with Raw(live_server.address) as raw:
        raw.send_bytes(b"\x00" * (MAX_MESSAGE_BYTES + 1))
        assert raw.receive_frame(timeout_ms=3000) is None, "ZeroMQ drops an oversized frame: no reply"
    bystander.check()
    with Raw(live_server.address) as raw:  # the same client, reconnected, is served
        assert raw.call("ping")["ok"] is True


def test_a_frame_of_exactly_the_size_limit_reaches_the_server(live_server, bystander):
    with Raw(live_server.address) as raw:
        raw.send_bytes(b"\x00" * MAX_MESSAGE_BYTES)  # nil, then extra data: not one msgpack value
        reply = unpack(raw.receive_frame(timeout_ms=30_000))
    error = expect_error(reply, "INVALID_ARGUMENT")
    assert reply["id"] is None and "extra data" in error["message"].lower()
    bystander.check()


def test_a_large_garbage_frame_under_the_limit_gets_invalid_argument(live_server, bystander):
    frame = b"\xc1" * (8 * 1024 * 1024)
    expect_error(exchange(live_server.address, frame), "INVALID_ARGUMENT")
    bystander.check()


# --- actions -----------------------------------------------------------------------------

def f4(values, shape=None, dtype="<f4") -> dict:
    data = np.asarray(values, dtype=np.float32).tobytes()
    return {"dtype": dtype, "shape": [len(values)] if shape is None else shape, "data": data}


NAN, INF = float("nan"), float("inf")
BAD_ACTIONS = [
    pytest.param([NAN] + ZERO[1:], id="nan"),
    pytest.param(ZERO[:5] + [INF], id="inf"),
    pytest.param([-INF] * 6, id="minus-inf"),
    pytest.param(f4([0, 0, NAN, 0, 0, 0]), id="nan-in-array-map"),
    pytest.param(ZERO[:5], id="5-dims"),
    pytest.param(ZERO + [0.0], id="7-dims"),
    pytest.param([], id="empty-list"),
    pytest.param([ZERO], id="nested-list"),
    pytest.param(0.0, id="scalar"),
    pytest.param("000000", id="string"),
    pytest.param(["0"] * 6, id="list-of-strings"),
    pytest.param(["x"] * 6, id="list-of-words"),
    pytest.param([None] * 6, id="list-of-nils"),
    pytest.param({"x": 1}, id="map"),
    pytest.param(None, id="nil"),
    pytest.param(b"\x00" * 24, id="bin"),
    pytest.param(f4(ZERO, shape=[2, 3]), id="array-map-2x3"),
    pytest.param(f4(ZERO, shape=[5]), id="array-map-wrong-byte-length"),
    pytest.param({**f4(ZERO), "data": b"\x00" * 23}, id="array-map-23-bytes"),
    pytest.param({**f4(ZERO), "dtype": ">f4"}, id="array-map-big-endian-dtype"),
    pytest.param({**f4(ZERO), "dtype": "<c8"}, id="array-map-complex-dtype"),
    pytest.param({**f4(ZERO), "dtype": "O"}, id="array-map-object-dtype"),
    pytest.param({**f4(ZERO), "dtype": 4}, id="array-map-dtype-int"),
    pytest.param({**f4(ZERO), "shape": [-6]}, id="array-map-negative-shape"),
    pytest.param({**f4(ZERO), "shape": 6}, id="array-map-shape-int"),
    pytest.param({**f4(ZERO), "shape": [1] * 9 + [6]}, id="array-map-10-dims"),
    pytest.param({**f4(ZERO), "data": "\x00" * 24}, id="array-map-data-as-string"),
]


@pytest.mark.parametrize("action", BAD_ACTIONS)
def test_a_bad_action_is_invalid_argument_and_does_not_step(live_server, bystander, episode, action):
    before = episode.sync()
    reply = episode.call("step", {"action": action})
    expect_error(reply, "INVALID_ARGUMENT")
    assert episode.server_t() == before, "a refused step advanced t"
    episode.step()  # the next good step: t = before + 1
    assert episode.t == before + 1
    bystander.check()


@pytest.mark.parametrize("body", [
    pytest.param({}, id="no-action"),
    pytest.param({"action": ZERO, "extra": 1}, id="extra-field"),
    pytest.param({"actions": ZERO}, id="misspelt-field"),
])
def test_a_bad_step_body_is_invalid_argument_and_does_not_step(live_server, bystander, episode, body):
    before = episode.sync()
    expect_error(episode.call("step", body), "INVALID_ARGUMENT")
    assert episode.server_t() == before
    episode.step()
    bystander.check()


@pytest.mark.parametrize("action", [
    pytest.param(f4(ZERO), id="array-map-f4"),
    pytest.param({"dtype": "<f8", "shape": [6], "data": np.zeros(6).tobytes()}, id="array-map-f8"),
    pytest.param([0, 0, 0, 0, 0, 0], id="int-list"),
    pytest.param([5.0, -5.0, 0, 0, 0, 0], id="out-of-range-is-clipped"),
])
def test_every_accepted_action_form_steps_once(live_server, bystander, episode, action):
    episode.sync()
    episode.step(action)
    bystander.check()


def test_reset_and_close_refuse_a_body(live_server, bystander, episode):
    before = episode.sync()
    expect_error(episode.call("reset", {"x": 1}), "INVALID_ARGUMENT")
    expect_error(episode.call("close", {"x": 1}), "INVALID_ARGUMENT")
    assert episode.server_t() == before  # neither a reset nor a close happened
    episode.step()
    bystander.check()


# --- sessions ----------------------------------------------------------------------------

@pytest.mark.parametrize("op", ["reset", "step", "close", "ping"])
def test_an_unknown_session_is_not_found(live_server, bystander, op):
    body = {"action": ZERO} if op == "step" else {}
    with Raw(live_server.address) as raw:
        expect_error(raw.call(op, body, session="s-000000000000000000000000"), "NOT_FOUND")
    bystander.check()


@pytest.mark.parametrize("op", ["reset", "step", "close"])
def test_a_session_op_without_a_session_is_invalid_argument(live_server, bystander, op):
    with Raw(live_server.address) as raw:
        expect_error(raw.call(op, {"action": ZERO} if op == "step" else {}), "INVALID_ARGUMENT")
    bystander.check()


@pytest.mark.parametrize("body, code", [
    pytest.param({"task": "no_such_task", "offset": 12, "pair": 0}, "NOT_FOUND", id="unknown-task"),
    pytest.param({"task": TASK, "offset": 13, "pair": 0}, "INVALID_ARGUMENT", id="unknown-offset"),
    pytest.param({"task": TASK, "offset": 12, "pair": 100}, "INVALID_ARGUMENT", id="pair-out-of-range"),
    pytest.param({"task": TASK, "offset": 12, "pair": -1}, "INVALID_ARGUMENT", id="negative-pair"),
    pytest.param({"task": TASK, "offset": "12", "pair": 0}, "INVALID_ARGUMENT", id="offset-as-string"),
    pytest.param({"task": TASK, "offset": 12, "pair": 0, "modalities": ["sonar"]}, "INVALID_ARGUMENT",
                 id="unknown-modality"),
    pytest.param({"task": TASK, "offset": 12, "pair": 0, "seed": -1}, "INVALID_ARGUMENT", id="negative-seed"),
    pytest.param({"task": TASK, "offset": 12, "pair": 0, "extra": 1}, "INVALID_ARGUMENT", id="unknown-field"),
])
def test_a_bad_open_opens_nothing(live_server, bystander, body, code):
    with Raw(live_server.address) as raw:
        reply = raw.call("open", body)
        assert "session" not in reply.get("body", {})
        error = expect_error(reply, code)
        if code == "NOT_FOUND":
            assert "no_such_task" in error["message"]
    bystander.check()


def test_step_before_reset_after_done_and_reset_again(live_server, bystander):
    session = Episode(live_server.address, pair=1)
    assert session.budget == BUDGET
    expect_error(session.call("step", {"action": ZERO}), "FAILED_PRECONDITION")  # before the first reset
    assert session.server_t() == 0
    session.reset()
    last = None
    for step in range(1, BUDGET + 1):
        last = session.step()  # asserts t == step
        assert last["done"] is (step == BUDGET), f"done={last['done']} at t={step} (success={last['success']})"
    assert last["success"] is False and session.t == BUDGET
    assert set(last["errors"]) == {"object_position_m", "object_orientation_deg", "ee_position_m",
                                   "ee_orientation_deg"}
    for _ in range(2):
        error = expect_error(session.call("step", {"action": ZERO}), "FAILED_PRECONDITION")
        assert "over" in error["message"]
    ping = session.raw.ok("ping", session=session.token)["session"]
    assert ping == {"t": BUDGET, "done": True, "idle_timeout_s": 600.0}
    bystander.check()
    session.reset()  # restarts the episode
    assert session.server_t() == 0
    session.step()
    session.step([1.0, 0, 0, 0, 0, -5.0])
    record = session.close()
    assert (record["task"], record["offset"], record["pair"], record["budget"], record["steps"]) == (TASK, OFFSET, 1,
                                                                                                   BUDGET, 2)
    assert record["actions"] == [ZERO, [1.0, 0, 0, 0, 0, -1.0]]  # clipped into [-1, 1]
    assert record["success"] is False and record["steps_to_success"] is None
    expect_error(session.call("step", {"action": ZERO}), "NOT_FOUND")  # closed
    expect_error(session.call("ping"), "NOT_FOUND")
    session.raw.close()
    bystander.check()


# --- the reply cache ---------------------------------------------------------------------

def test_a_repeated_step_is_answered_from_the_cache(live_server, bystander, episode):
    before = episode.sync()
    frame = pack(request("step", {"action": ZERO}, request_id=new_id("dup"), session=episode.token))
    first = episode.raw.exchange(frame)
    with Raw(live_server.address) as raw:
        raw.send_bytes(frame)
        second_frame = raw.receive_frame()
    episode.raw.send_bytes(frame)
    third_frame = episode.raw.receive_frame()
    assert first["ok"] and first["body"]["t"] == before + 1
    assert second_frame == third_frame == pack(first), "a retried step must get the byte-identical first reply"
    assert episode.server_t() == before + 1, "a retried step stepped again"
    episode.t = before + 1
    episode.step()
    bystander.check()


def test_a_duplicate_in_flight_waits_for_the_first_reply(live_server, bystander, episode):
    before = episode.sync()
    frame = pack(request("step", {"action": ZERO}, request_id=new_id("inflight"), session=episode.token))
    with Raw(live_server.address, dealer=True) as raw:
        raw.send_bytes(frame)
        raw.send_bytes(frame)  # before the first is answered: parked, then answered with the same frame
        replies = [raw.receive_frame(), raw.receive_frame()]
    assert None not in replies and replies[0] == replies[1]
    assert unpack(replies[0])["body"]["t"] == before + 1
    assert episode.server_t() == before + 1
    episode.t = before + 1
    bystander.check()


def test_an_id_reused_for_another_request_is_invalid_argument(live_server, bystander, episode):
    before = episode.sync()
    request_id = new_id("reuse")
    first = episode.call("step", {"action": ZERO}, request_id=request_id)
    assert first["body"]["t"] == before + 1
    error = expect_error(episode.call("step", {"action": [0.1] + ZERO[1:]}, request_id=request_id),
                         "INVALID_ARGUMENT")
    assert request_id in error["message"]
    expect_error(episode.call("reset", request_id=request_id), "INVALID_ARGUMENT")  # other op, same id
    assert episode.server_t() == before + 1
    # the same id in another session, or session-less, is another request
    with Raw(live_server.address) as raw:
        assert raw.call("ping", request_id=request_id)["ok"] is True
    other = bystander.episode
    other_t = other.sync()
    reply = other.call("step", {"action": ZERO}, request_id=request_id)
    assert reply["ok"] is True and reply["body"]["t"] == other_t + 1
    other.t, other.done = reply["body"]["t"], reply["body"]["done"]
    episode.t = before + 1
    bystander.check()


def test_session_less_replies_are_cached_too(live_server, bystander):
    request_id = new_id("cached-hello")
    frame = pack(request("ping", request_id=request_id))
    with Raw(live_server.address) as raw:
        first = raw.exchange(frame)
        raw.send_bytes(frame)
        again = raw.receive_frame()
    assert again == pack(first), "a retried ping must return the first reply (same time field)"
    bystander.check()


def test_a_step_retried_within_the_cache_window_is_still_cached(live_server, bystander, episode):
    before = episode.sync()
    frame = pack(request("step", {"action": ZERO}, request_id=new_id("window"), session=episode.token))
    first = episode.raw.exchange(frame)
    for _ in range(SESSION_REPLIES - 2):  # later requests of the same session, inside the documented window
        episode.raw.ok("ping", session=episode.token)
    episode.raw.send_bytes(frame)
    again = episode.raw.receive_frame()
    episode.t = episode.server_t()
    episode.done = episode.t >= BUDGET
    assert episode.t == before + 1, "the retried step stepped again"
    assert again == pack(first)


def test_a_retried_close_returns_the_record_again(live_server, bystander):
    session = Episode(live_server.address, pair=2)
    session.reset()
    session.step()
    frame = pack(request("close", request_id=new_id("close"), session=session.token))
    first = session.raw.exchange(frame)
    assert first["ok"] and first["body"]["record"]["steps"] == 1
    session.raw.send_bytes(frame)  # the Lazy Pirate retry of a close whose reply was lost
    again = session.raw.receive_frame()
    session.raw.close()
    bystander.check()
    assert unpack(again).get("ok") is True, unpack(again).get("error")
    assert again == pack(first)


def test_a_bad_array_error_carries_the_request_id(live_server, bystander, episode):
    request_id = new_id("bad-array")
    reply = episode.call("step", {"action": {**f4(ZERO), "dtype": ">f4"}}, request_id=request_id)
    expect_error(reply, "INVALID_ARGUMENT")
    bystander.check()
    assert reply["id"] == request_id


# --- uploads and submissions -------------------------------------------------------------

def test_an_upload_chunk_at_the_wrong_offset_stores_nothing(live_server, bystander):
    with Raw(live_server.address) as raw:
        begun = raw.ok("upload_begin", {"size": 3000, "sha256": "0" * 64})
        upload_id = begun["upload"]
        assert raw.ok("upload_chunk", {"upload": upload_id, "offset": 0, "data": b"a" * 1000})["received"] == 1000
        for offset in (0, 999, 1001, 5000, -1):
            error = expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": offset, "data": b"b" * 10}),
                                 "FAILED_PRECONDITION")
            assert "1000" in error["message"], "the expected offset is named"
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": 1000, "data": "text"}),
                     "INVALID_ARGUMENT")
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": 1000, "data": b""}), "INVALID_ARGUMENT")
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": 1000, "data": b"c" * 2001}),
                     "INVALID_ARGUMENT")  # runs past the announced size
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": True, "data": b"c"}), "INVALID_ARGUMENT")
        expect_error(raw.call("submit", {"upload": upload_id, "task": TASK}), "FAILED_PRECONDITION")  # incomplete
        # nothing of the refused chunks was stored: the next chunk at 1000 is accepted
        assert raw.ok("upload_chunk", {"upload": upload_id, "offset": 1000, "data": b"d" * 10})["received"] == 1010
        part = live_server.state_dir / "uploads" / f"{upload_id}.part"
        assert part.read_bytes() == b"a" * 1000 + b"d" * 10
    bystander.check()


@pytest.mark.parametrize("body, code", [
    pytest.param({"size": 10, "sha256": "A" * 64}, "INVALID_ARGUMENT", id="upper-case-sha"),
    pytest.param({"size": 10, "sha256": "0" * 63}, "INVALID_ARGUMENT", id="short-sha"),
    pytest.param({"size": 0, "sha256": "0" * 64}, "INVALID_ARGUMENT", id="size-0"),
    pytest.param({"size": "10", "sha256": "0" * 64}, "INVALID_ARGUMENT", id="size-as-string"),
    pytest.param({"size": 2**40, "sha256": "0" * 64}, "RESOURCE_EXHAUSTED", id="too-large"),
])
def test_a_bad_upload_begin_is_refused(live_server, bystander, body, code):
    with Raw(live_server.address) as raw:
        error = expect_error(raw.call("upload_begin", body), code)
        assert error["retryable"] is False
    bystander.check()


def test_unknown_upload_and_job_are_not_found(live_server, bystander):
    with Raw(live_server.address) as raw:
        expect_error(raw.call("upload_chunk", {"upload": "u-0000000000000000", "offset": 0, "data": b"x"}),
                     "NOT_FOUND")
        expect_error(raw.call("submit", {"upload": "u-0000000000000000", "task": TASK}), "NOT_FOUND")
        for op in ("job_status", "job_result", "cancel"):
            expect_error(raw.call(op, {"job": "j-000000000000"}), "NOT_FOUND")
    bystander.check()


def test_a_submit_with_the_wrong_sha256_is_failed_precondition(live_server, bystander):
    data = reference_tar()
    with Raw(live_server.address) as raw:
        upload_id = upload(raw, data, sha256=hashlib.sha256(data + b"x").hexdigest())
        error = expect_error(raw.call("submit", {"upload": upload_id, "task": TASK, "pairs_per_offset": 1,
                                                 "offsets": [12]}), "FAILED_PRECONDITION")
        assert "sha256" in error["message"]
        assert raw.ok("results")["results"] == []  # no job was created
    bystander.check()


class _Trap:
    """Unpickling this creates the marker file (pickle calls builtins.open(marker, 'w'))."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return open, (self.marker, "w")


@pytest.mark.parametrize("kind", ["raw-pickle", "raw-pickle-protocol-0", "tar-with-pickled-safetensors"])
def test_a_pickle_is_refused_and_never_unpickled(live_server, bystander, tmp_path, kind):
    marker = tmp_path / f"unpickled-{kind}"
    trap = pickle.dumps({"state_dict": _Trap(str(marker))}, protocol=0 if kind.endswith("0") else 4)
    assert b"open" in trap
    if kind == "tar-with-pickled-safetensors":
        data = canonical_tar({"config.json": (REFERENCE / "config.json").read_bytes(), "model.safetensors": trap})
    else:
        data = trap
    with Raw(live_server.address) as raw:
        upload_id = upload(raw, data)
        reply = raw.call("submit", {"upload": upload_id, "task": TASK, "pairs_per_offset": 1, "offsets": [12]},
                         timeout_ms=120_000)
        error = expect_error(reply, "INVALID_ARGUMENT")
        assert "UnsafeCheckpoint" in error["message"] and "pickle" in error["message"], error
        assert raw.ok("results")["results"] == []
    assert not marker.exists(), "the server unpickled the upload"
    bystander.check()
    assert not marker.exists()


# --- many clients at once ----------------------------------------------------------------

def test_eight_concurrent_clients_each_play_an_episode(live_server, bystander):
    pairs = [0, 1, 2, 3, 0, 1, 2, 3]  # each pair twice: the two plays must agree exactly
    results: list = [None] * len(pairs)
    start = threading.Barrier(len(pairs))

    def play(slot: int) -> None:
        try:
            start.wait(timeout=60)
            session = Episode(live_server.address, pair=pairs[slot])
            session.reset()
            steps = [session.step() for _ in range(BUDGET)]  # each asserts t advanced by one
            record = session.close()
            session.raw.close()
            results[slot] = (steps, record)
        except BaseException as error:  # noqa: BLE001 - reported by the main thread
            results[slot] = error

    threads = [threading.Thread(target=play, args=(slot,), daemon=True) for slot in range(len(pairs))]
    for thread in threads:
        thread.start()
    deadline = time.monotonic() + 200
    while any(thread.is_alive() for thread in threads):  # the bystander keeps stepping meanwhile
        assert time.monotonic() < deadline, "a client thread hung"
        bystander.check()
        time.sleep(0.2)
    errors = [r for r in results if isinstance(r, BaseException)]
    assert not errors, errors
    for slot, (steps, record) in enumerate(results):
        assert [s["t"] for s in steps] == list(range(1, BUDGET + 1))
        assert [s["done"] for s in steps] == [False] * (BUDGET - 1) + [True]
        assert (record["task"], record["offset"], record["pair"], record["budget"]) == (TASK, OFFSET, pairs[slot],
                                                                                       BUDGET)
        assert record["steps"] == BUDGET and record["seed"] == 0 and record["success"] is False
        assert record["actions"] == [ZERO] * BUDGET
        assert record["final_errors"] == steps[-1]["errors"]
    for slot in range(4):  # the same pair played twice at once gives the same episode
        assert results[slot][1]["final_errors"] == results[slot + 4][1]["final_errors"]
        assert results[slot][1]["initial_errors"] == results[slot + 4][1]["initial_errors"]
    assert len({str(results[slot][1]["final_errors"]) for slot in range(4)}) == 4, "pairs must differ"
    bystander.check()
