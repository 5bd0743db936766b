"""Regression tests for the defects of issue 10's attack run, over a real server on loopback.

Each case sends the frames that killed, stalled or confused the server before, and then
asserts the typed reply, that the server still answers a fresh socket, and that a
bystander session on another socket is untouched (conftest.Bystander).
"""
from __future__ import annotations

import hashlib

import pytest

from cw_client.shared.protocol import MAX_NESTING, MAX_REQUEST_ELEMENTS, pack, request, unpack
from cw_server.service.replies import CLIENT_REPLIES
from tests.service.wire import TASK, ZERO, Episode, Raw, expect_error, new_id, raw_msgpack, upload

pytestmark = pytest.mark.timeout(240)

MIXED_KEYS = bytes.fromhex("84a17601a2696401a26f70a470696e67a4626f647982a16101c4016202")  # body {"a":1, b"b":2}
# A decoder without a bound took 160 s for this (and 21 s for 4 MiB of nils); the scan stops
# after MAX_REQUEST_ELEMENTS headers, so a reply within this window shows the bound holds.
PROMPT_MS = 5_000


def nested(depth: int, leaf=0.0):
    value = leaf
    for _ in range(depth):
        value = [value]
    return value


def map_header(count: int) -> bytes:
    return b"\xdf" + count.to_bytes(4, "big")


def array_header(count: int) -> bytes:
    return b"\xdd" + count.to_bytes(4, "big")


@pytest.fixture(scope="module")
def episode(live_server):
    session = Episode(live_server.address, pair=1)
    session.reset()
    yield session
    session.raw.close()


def exchange(address: str, frame: bytes, timeout_ms: int = 30_000) -> dict:
    with Raw(address) as raw:
        return raw.exchange(frame, timeout_ms)


# --- str-only map keys -------------------------------------------------------------------

@pytest.mark.parametrize("frame", [
    pytest.param(MIXED_KEYS, id="the-30-byte-frame"),
    pytest.param(raw_msgpack({"v": 1, "id": 2, "op": "ping", "body": {"x": [{"a": 1, b"b": 2}]}}), id="nested-deep"),
    pytest.param(raw_msgpack({"v": 1, "id": 3, "op": "no_such_op", "body": {"a": 1, b"b": 2}}), id="unknown-op"),
    pytest.param(raw_msgpack({"v": 1, "id": 4, "op": "ping", "body": {b"b": 2}}), id="bin-key-only"),
    pytest.param(raw_msgpack({"v": 1, "id": 5, "op": "ping", "body": {1: 2, "a": 1}}), id="int-and-str-keys"),
])
def test_a_map_key_that_is_not_a_string_is_invalid_argument(live_server, bystander, frame):
    error = expect_error(exchange(live_server.address, frame), "INVALID_ARGUMENT")
    assert "keys must be strings" in error["message"]
    bystander.check()


def test_mixed_keys_in_a_session_request_change_nothing(live_server, bystander, episode):
    before = episode.sync()
    frame = raw_msgpack({"v": 1, "id": new_id("mixed"), "op": "step", "session": episode.token,
                         "body": {"action": ZERO, b"x": 1}})
    expect_error(episode.raw.exchange(frame), "INVALID_ARGUMENT")
    assert episode.server_t() == before
    episode.step()
    bystander.check()


# --- a body that is an array map: one INVALID_ARGUMENT reply on every op (issue 22, item 2)

ARRAY_BODY_FRAME = bytes.fromhex("84a17601a26964a961622d6f70656e2d30a26f70a46f70656ea4626f647983a56474797065a33c6634"
                                 "a573686170659100a464617461c400")  # open with body {dtype: <f4, shape: [0], data: b""}
ARRAY_BODY = {"dtype": "<f4", "shape": [0], "data": b""}


def one_reply(address: str, frame: bytes) -> dict:
    """The one reply a DEALER gets to FRAME; asserts that no second one follows."""
    with Raw(address, dealer=True) as raw:
        raw.send_bytes(frame)
        reply = raw.receive_frame(30_000)
        assert reply is not None, "no reply"
        assert raw.receive_frame(300) is None, "a second reply"
        return unpack(reply)


def audit_lines(server) -> int:
    path = server.state_dir / "audit.jsonl"
    return len(path.read_text().splitlines()) if path.exists() else 0


def test_the_issues_array_body_frame_gets_one_invalid_argument_reply(live_server, bystander):
    before = audit_lines(live_server)
    reply = one_reply(live_server.address, ARRAY_BODY_FRAME)
    error = expect_error(reply, "INVALID_ARGUMENT")
    assert reply["id"] == "ab-open-0" and "map of the op's fields" in error["message"]
    assert audit_lines(live_server) == before  # refused before anything, so nothing to audit
    bystander.check()


def test_an_array_body_gets_one_invalid_argument_reply_on_every_op(live_server, bystander, episode):
    with Raw(live_server.address) as raw:
        ops = raw.ok("hello")["ops"]
    assert {"open", "step", "submit", "publish", "upload_chunk"} <= set(ops)
    t = episode.sync()
    for op in [*ops, "no_such_op"]:
        for body in (ARRAY_BODY, {"dtype": "<f4", "shape": [2], "data": b"\0" * 8}):
            message = {"v": 1, "id": f"array-body-{op}", "op": op, "body": body}
            if op in ("reset", "step", "close", "ping"):
                message["session"] = episode.token
            reply = one_reply(live_server.address, raw_msgpack(message))
            assert reply["id"] == message["id"], op
            assert "map of the op's fields" in expect_error(reply, "INVALID_ARGUMENT")["message"], op
    assert episode.server_t() == t  # no reset, step or close ran
    episode.step()
    bystander.check()


# --- nesting at the limit: refused in the loop, never crashing the session's worker ------

@pytest.mark.parametrize("depth", [MAX_NESTING - 4, MAX_NESTING - 3, MAX_NESTING - 2, MAX_NESTING - 1, MAX_NESTING])
def test_a_deeply_nested_action_fails_alone_and_the_session_lives_on(live_server, bystander, episode, depth):
    """The envelope and body are two levels, so an action of MAX_NESTING - 2 levels is the
    deepest frame the loop accepts and forwards; the worker refuses it as an action."""
    before = episode.sync()
    error = expect_error(episode.call("step", {"action": nested(depth)}), "INVALID_ARGUMENT")
    if depth > MAX_NESTING - 2:
        assert "nested deeper" in error["message"]
    else:
        assert "action must be" in error["message"]
    assert episode.server_t() == before, "a refused step changed the session"
    episode.step()
    bystander.check()


# --- bounded decoding work ---------------------------------------------------------------

@pytest.mark.parametrize("frame", [
    pytest.param(array_header(8 * 1024 * 1024) + b"\x80" * (8 * 1024 * 1024), id="8MiB-of-empty-maps"),
    pytest.param(array_header(4 * 1024 * 1024) + b"\xc0" * (4 * 1024 * 1024), id="4MiB-of-nils"),
    pytest.param(b"\x84\xa1v\x01\xa2id\x01\xa2op\xa4ping\xa4body\x81\xa1x" + array_header(2_000_000)
                 + b"\x90" * 2_000_000, id="body-of-2M-empty-lists"),
    pytest.param(map_header(3_000_000) + b"\xa1k\x80" * 3_000_000, id="map-of-3M-entries"),
    pytest.param(raw_msgpack({"v": 1, "id": 6, "op": "ping", "body": {"x": [0] * MAX_REQUEST_ELEMENTS}}),
                 id="just-over-the-element-limit"),
])
def test_a_frame_of_many_small_values_is_refused_promptly(live_server, bystander, frame):
    error = expect_error(exchange(live_server.address, frame, timeout_ms=PROMPT_MS), "INVALID_ARGUMENT")
    assert "at most" in error["message"]
    bystander.check()


def test_a_frame_within_the_element_limit_reaches_its_op(live_server, bystander):
    frame = raw_msgpack({"v": 1, "id": new_id("many"), "op": "task_spec",
                         "body": {"task": TASK, "modalities": ["x"] * (MAX_REQUEST_ELEMENTS - 20)}})
    error = expect_error(exchange(live_server.address, frame), "INVALID_ARGUMENT")
    assert "msgpack values" not in error["message"], error  # refused by task_spec, not by the scan
    bystander.check()


# --- the session-less reply cache is per client ------------------------------------------

def test_two_clients_with_the_same_id_get_their_own_replies(live_server, bystander):
    with Raw(live_server.address) as first, Raw(live_server.address) as second:
        assert "ops" in first.ok("hello", request_id=1)
        tasks = second.ok("list_tasks", request_id=1)  # not "id already used", not the hello reply
        assert "tasks" in tasks and "ops" not in tasks
    bystander.check()


def test_ids_sent_first_by_an_attacker_do_not_break_a_client(live_server, bystander):
    with Raw(live_server.address) as attacker:
        for i in range(1, 51):
            attacker.ok("ping", request_id=i)
    with Raw(live_server.address) as victim:
        for i in range(1, 51):
            assert "ops" in victim.ok("hello", request_id=i)
    bystander.check()


def test_another_clients_traffic_does_not_evict_a_cached_upload_chunk(live_server, bystander):
    data = b"0123456789"
    with Raw(live_server.address) as victim, Raw(live_server.address) as attacker:
        begun = victim.ok("upload_begin", {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
        chunk = pack(request("upload_chunk", {"upload": begun["upload"], "offset": 0, "data": data[:5]},
                             request_id="chunk-1"))
        assert victim.exchange(chunk)["body"]["received"] == 5
        for i in range(CLIENT_REPLIES + 76):
            attacker.ok("ping", request_id=i)
        again = victim.exchange(chunk)  # the retry of a lost reply: cached, not a replayed offset
        assert again["ok"] is True and again["body"]["received"] == 5, again
        victim.ok("upload_abort", {"upload": begun["upload"]})
    bystander.check()


# --- uploads: refusal and abort free the slot --------------------------------------------

def test_a_refused_checkpoint_frees_its_upload_at_once(live_server, bystander):
    with Raw(live_server.address) as raw:
        upload_id = upload(raw, b"not a checkpoint at all")
        reply = raw.call("submit", {"upload": upload_id, "task": TASK, "pairs_per_offset": 1, "offsets": [12]},
                         timeout_ms=120_000)
        expect_error(reply, "INVALID_ARGUMENT")
        expect_error(raw.call("upload_chunk", {"upload": upload_id, "offset": 0, "data": b"x"}), "NOT_FOUND")
        expect_error(raw.call("upload_abort", {"upload": upload_id}), "NOT_FOUND")
    bystander.check()


def test_upload_abort_frees_the_slots_of_a_full_store(live_server, bystander):
    with Raw(live_server.address) as raw:
        begun = []
        while True:
            reply = raw.call("upload_begin", {"size": 10, "sha256": "0" * 64})
            if not reply["ok"]:
                assert expect_error(reply, "RESOURCE_EXHAUSTED")["retryable"] is True
                break
            begun.append(reply["body"]["upload"])
            assert len(begun) <= 64, "the store has no upload limit"
        for upload_id in begun:
            assert raw.ok("upload_abort", {"upload": upload_id}) == {"upload": upload_id, "aborted": True}
        again = raw.ok("upload_begin", {"size": 10, "sha256": "0" * 64})["upload"]
        raw.ok("upload_abort", {"upload": again})
    bystander.check()


# --- job size caps and the wrong codes ---------------------------------------------------

def test_hello_advertises_the_job_limits(live_server):
    with Raw(live_server.address) as raw:
        limits = raw.ok("hello", {"client": "t"})["limits"]
    assert {"max_seeds", "max_pairs_per_offset", "max_episodes", "max_request_elements", "max_nesting"} <= set(limits)
    assert limits["max_request_elements"] == MAX_REQUEST_ELEMENTS


@pytest.mark.parametrize("spec, words", [
    pytest.param({"seeds": list(range(17))}, "seeds", id="17-seeds"),
    pytest.param({"pairs_per_offset": 10**9}, "pairs_per_offset", id="pairs-1e9"),
    pytest.param({"pairs_per_offset": 0}, "pairs_per_offset", id="pairs-0"),
    pytest.param({"seeds": list(range(16)), "pairs_per_offset": 100}, "episodes", id="too-many-episodes"),
    pytest.param({"seeds": list(range(10000))}, "at most", id="seeds-range-10000"),
])
def test_an_oversized_job_is_refused_at_submit(live_server, bystander, spec, words):
    with Raw(live_server.address) as raw:
        upload_id = raw.ok("upload_begin", {"size": 10, "sha256": "0" * 64})["upload"]
        error = expect_error(raw.call("submit", {"upload": upload_id, "task": TASK, **spec}), "INVALID_ARGUMENT")
        assert words in error["message"], error
        raw.ok("upload_abort", {"upload": upload_id})
    bystander.check()


@pytest.mark.parametrize("op, body", [
    *[pytest.param(op, body, id=f"{op}-{label}") for op in ("job_status", "job_result", "cancel", "publish")
      for label, body in (("missing", {}), ("int", {"job": 5}), ("list", {"job": ["j-1"]}), ("empty", {"job": ""}))],
    *[pytest.param(op, body, id=f"{op}-{label}") for op in ("upload_chunk", "upload_abort")
      for label, body in (("missing", {}), ("int", {"upload": 5}), ("bin", {"upload": b"u-1"}))],
    pytest.param("submit", {"task": TASK}, id="submit-without-upload"),
    pytest.param("hello", {"client": 5}, id="hello-client-int"),
    pytest.param("hello", {"client": "x" * 101}, id="hello-client-too-long"),
])
def test_a_missing_or_mistyped_field_is_invalid_argument(live_server, bystander, op, body):
    with Raw(live_server.address) as raw:
        expect_error(raw.call(op, body), "INVALID_ARGUMENT")
    bystander.check()


def test_an_unknown_op_with_a_large_name_gets_a_short_message(live_server, bystander):
    frame = raw_msgpack({"v": 1, "id": 7, "op": "x" * 1_000_000, "body": {}})
    error = expect_error(exchange(live_server.address, frame), "UNIMPLEMENTED")
    assert len(error["message"]) < 1_000
    bystander.check()
