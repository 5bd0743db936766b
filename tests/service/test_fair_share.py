"""No user starves the others (issue 22, item 4), over real sockets: upload slots are bounded
per user and only progress renews an upload's lease; a pipelined burst of submissions gets
exactly the daily quota; a slow validation is killed at its wall-clock limit without holding
up another client's, in a process used once; a model that returns NaN fails its job at once."""
from __future__ import annotations

import pytest

from cw_client.shared.protocol import pack, request, unpack
from cw_server.model.onnx.format import ENCODER, PREDICTOR
from tests.live_server import LiveServer
from tests.model import onnx_graphs
from tests.service.wire import (
    OPEN_TIMEOUT_MS,
    Raw,
    expect_error,
    new_id,
    pid_alive,
    session_workers,
    upload,
    wait_children_idle,
    wait_job,
    wait_until,
)

pytestmark = pytest.mark.timeout(600)

IDLE_S = 5.0
LIMIT_S = 10.0  # validate_timeout_s: a slow graph runs far longer, a valid one far shorter
# without authentication every client is one user: each test spends its own task's daily quota
BURST_TASK, SLOW_TASK, NAN_TASK = "insertion_peg", "screwing_bulb", "insertion_power"
SLICE = {"pairs_per_offset": 1, "offsets": [12]}


# --- upload slots and leases, under CURVE -----------------------------------------------

@pytest.fixture(scope="module")
def curve_server(keys, tmp_path_factory):
    with LiveServer(tmp_path_factory.mktemp("slots"), "--auth-dir", str(keys["auth"]), "--spare-workers", "0",
                    "--validators", "1", "--max-uploads", "3", "--max-user-uploads", "2",
                    "--idle-timeout-s", str(IDLE_S), curve=(keys["server"], keys["alice"])) as live:
        yield live


def as_user(server, keys, user: str) -> Raw:
    return Raw(server.address, curve=(keys["server"], keys[user]))


def begin(raw: Raw, size: int = 1) -> dict:
    return raw.call("upload_begin", {"size": size, "sha256": "0" * 64})


def test_one_user_cannot_hold_every_upload_slot(curve_server, keys):
    with as_user(curve_server, keys, "alice") as alice, as_user(curve_server, keys, "bob") as bob:
        held = [alice.ok("upload_begin", {"size": 1, "sha256": "0" * 64})["upload"] for _ in range(2)]
        error = expect_error(begin(alice), "RESOURCE_EXHAUSTED")
        assert "max_user_uploads" in error["message"] and error["retryable"] is True
        bobs = bob.ok("upload_begin", {"size": 1, "sha256": "0" * 64})["upload"]  # alice's share left room
        error = expect_error(begin(bob), "RESOURCE_EXHAUSTED")  # now all 3 slots are taken
        assert "max_uploads" in error["message"] and "max_user_uploads" not in error["message"]
        alice.ok("upload_abort", {"upload": held[0]})
        again = bob.ok("upload_begin", {"size": 1, "sha256": "0" * 64})["upload"]
        for raw, upload_id in ((alice, held[1]), (bob, bobs), (bob, again)):
            raw.ok("upload_abort", {"upload": upload_id})


def test_only_an_accepted_chunk_renews_an_uploads_lease(curve_server, keys):
    """alice's upload gets only failing chunks, bob's a good one each time: alice's expires
    after the idle timeout, bob's lives on for as long as it makes progress."""
    with as_user(curve_server, keys, "alice") as alice, as_user(curve_server, keys, "bob") as bob:
        stalled = alice.ok("upload_begin", {"size": 10, "sha256": "0" * 64})["upload"]
        moving = bob.ok("upload_begin", {"size": 10_000, "sha256": "0" * 64})["upload"]
        sent = []

        def stalled_expired() -> bool:
            reply = alice.call("upload_chunk", {"upload": stalled, "offset": 5, "data": b"x"})  # wrong offset
            body = bob.ok("upload_chunk", {"upload": moving, "offset": len(sent), "data": b"y"})
            sent.append(1)
            assert body["received"] == len(sent)
            if reply["ok"] is False and reply["error"]["code"] == "NOT_FOUND":
                return True
            expect_error(reply, "FAILED_PRECONDITION")
            return False

        wait_until(stalled_expired, 6 * IDLE_S, "the upload that got only failing chunks to expire", interval_s=0.2)
        last = bob.ok("upload_chunk", {"upload": moving, "offset": len(sent), "data": b"y"})
        assert last["received"] == len(sent) + 1
        bob.ok("upload_abort", {"upload": moving})


# --- submissions and validation, without authentication ----------------------------------

@pytest.fixture(scope="module")
def server(tmp_path_factory):
    state = tmp_path_factory.mktemp("fair")
    config = state.parent / f"{state.name}.toml"
    config.write_text("[quotas]\nsubmissions_per_task_per_day = 2\n")
    with LiveServer(state, "--config", str(config), "--spare-workers", "0", "--validators", "2",
                    "--validate-timeout-s", str(LIMIT_S)) as live:
        yield live


@pytest.fixture(scope="module")
def archives(tmp_path_factory) -> dict[str, bytes]:
    folder = tmp_path_factory.mktemp("archives")
    made = {"valid": {}, "burst": {"task": BURST_TASK}, "nan": {"task": NAN_TASK},
            "loop": {"graphs": {ENCODER: onnx_graphs.runaway_encoder(), PREDICTOR: onnx_graphs.predictor()},
                     "task": SLOW_TASK},
            "matmul": {"graphs": {ENCODER: onnx_graphs.slow_matmul_encoder(), PREDICTOR: onnx_graphs.predictor()},
                       "task": SLOW_TASK}}
    made["nan"]["graphs"] = {ENCODER: onnx_graphs.nan_on_data_encoder(), PREDICTOR: onnx_graphs.predictor()}
    return {name: open(onnx_graphs.archive(folder / f"{name}.tar", **changes), "rb").read()
            for name, changes in made.items()}


def replies(raw: Raw, count: int, timeout_ms: int = OPEN_TIMEOUT_MS) -> dict:
    """The next COUNT replies on a DEALER, by request id."""
    found = {}
    for _ in range(count):
        frame = raw.receive_frame(timeout_ms)
        assert frame is not None, f"only {len(found)} of {count} replies arrived"
        reply = unpack(frame)
        found[reply["id"]] = reply
    return found


def test_a_pipelined_burst_of_submissions_gets_exactly_the_daily_quota(server, archives):
    with Raw(server.address) as setup:
        uploads = [upload(setup, archives["burst"]) for _ in range(3)]
    run = {"task": BURST_TASK, "modalities": ["pointcloud"], "name": "burst", **SLICE}
    burst = [("submit", {"upload": uploads[0], "task": BURST_TASK, **SLICE}), ("run_begin", run),
             ("submit", {"upload": uploads[1], "task": BURST_TASK, **SLICE}), ("run_begin", run),
             ("submit", {"upload": uploads[2], "task": BURST_TASK, **SLICE})]
    with Raw(server.address, dealer=True) as dealer:
        ids = [new_id(op) for op, _ in burst]
        for request_id, (op, body) in zip(ids, burst, strict=True):  # all sent before any reply is read
            dealer.send_bytes(pack(request(op, body, request_id=request_id)))
        answered = replies(dealer, len(burst))
        accepted = [request_id for request_id in ids if answered[request_id]["ok"]]
        assert accepted == ids[:2], {i: answered[i].get("error") for i in ids}  # the first two, in arrival order
        for request_id in ids[2:]:
            error = expect_error(answered[request_id], "RESOURCE_EXHAUSTED")
            assert "2 submissions" in error["message"]
        submitted, run_begun = answered[ids[0]]["body"], answered[ids[1]]["body"]
        with Raw(server.address) as raw:
            raw.ok("cancel", {"job": submitted["job"]})
            raw.ok("close", session=run_begun["session"], timeout_ms=OPEN_TIMEOUT_MS)
            for upload_id in uploads[1:]:  # a submit refused by its quota changed nothing: its upload is kept
                assert raw.ok("upload_abort", {"upload": upload_id})["aborted"] is True


def test_a_slow_validation_is_killed_at_its_limit_and_holds_up_no_other_client(server, archives):
    """Client A submits two graphs that run far past the limit (a 10^12-trip Loop, and one
    8192^3 MatMul, a single node onnxruntime cannot stop); client B, after both are in, a
    valid one: B is answered before either of A's, each of A's is refused naming the limit,
    and every validation's process is replaced by a fresh one."""
    wait_until(lambda: len(session_workers(server.process.pid)) == 2, 60, "the burst's session worker to exit")
    wait_children_idle(server.process.pid)
    validators = set(session_workers(server.process.pid))  # no sessions: these are the two validators
    with Raw(server.address) as setup:
        slow = [upload(setup, archives["loop"]), upload(setup, archives["matmul"])]
        valid = upload(setup, archives["valid"])
    with Raw(server.address, dealer=True) as a, Raw(server.address, dealer=True) as b:
        a_ids = [new_id("slow") for _ in slow]
        for request_id, upload_id in zip(a_ids, slow, strict=True):
            a.send_bytes(pack(request("submit", {"upload": upload_id, "task": SLOW_TASK, **SLICE},
                                      request_id=request_id)))
        ping = new_id("ping")
        a.send_bytes(pack(request("ping", request_id=ping)))  # answered in order: both submits are in
        assert unpack(a.receive_frame())["id"] == ping
        b.send_bytes(pack(request("submit", {"upload": valid, "task": "insertion_usb", **SLICE},
                                  request_id=new_id("valid"))))
        answer = unpack(b.receive_frame(OPEN_TIMEOUT_MS))
        assert answer["ok"], answer.get("error")
        assert a.socket.poll(0) == 0, "one of A's slow validations was answered before B's valid one"
        with Raw(server.address) as raw:
            raw.ok("cancel", {"job": answer["body"]["job"]})
        refused = replies(a, 2, timeout_ms=int(4 * LIMIT_S * 1000) + OPEN_TIMEOUT_MS)
        for request_id in a_ids:
            error = expect_error(refused[request_id], "INVALID_ARGUMENT")
            assert error["message"].startswith("ValidationTimeout:") and f"{LIMIT_S:g} s limit" in error["message"]

    def replaced() -> bool:  # three validations done: three processes gone, two fresh ones in their place
        alive = set(session_workers(server.process.pid))
        return len(alive) == 2 and not any(pid_alive(p) for p in validators)

    wait_until(replaced, 60, "every used validator process to be replaced", interval_s=0.5)
    assert server.alive()


def test_a_model_that_returns_nan_fails_its_job_at_once(server, archives):
    with Raw(server.address) as raw:
        upload_id = upload(raw, archives["nan"])
        job = raw.ok("submit", {"upload": upload_id, "task": NAN_TASK, **SLICE}, timeout_ms=OPEN_TIMEOUT_MS)["job"]
        status = wait_job(raw, job, timeout_s=300)
    assert status["state"] == "failed" and status["restarts"] == 0, status
    assert "the model failed (not retried" in status["message"] and "NaN" in status["message"], status["message"]

