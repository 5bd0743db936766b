"""The Client over real sockets: Lazy Pirate against stand-in sockets, then every session op
and typed error against the real server (the module's `live_server`)."""
from __future__ import annotations

import re
import time

import msgpack
import numpy as np
import pytest
import zmq

from cw_client.client import Client
from cw_client.remote_env import RemoteEnv
from cw_client.shared import errors
from cw_client.shared.protocol import encode_array, pack, reply_error, reply_ok, request, unpack
from tests.client.fake_server import FakeServer, echo

TASK = "insertion_usb"


# --- Lazy Pirate over stand-in sockets ------------------------------------------------------


def test_a_dropped_request_is_resent_with_the_same_id_on_a_new_socket():
    def drop_first(request, index):
        return None if index == 0 else echo(request, index)

    # drop_s = 1.5 timeouts: the reply to the first attempt comes after the client reopened
    with FakeServer(drop_first, drop_s=0.3) as server, Client(server.address, timeout_s=0.2, retries=3) as client:
        body = client.call("ping")
    assert body == {"op": "ping", "body": {}}  # the retry's answer, not the late one to the closed socket
    assert len(server.requests) >= 2 and all(r == server.requests[0] for r in server.requests)


def test_a_reply_to_another_id_is_discarded():
    def stale_first(request, index):
        return reply_ok("stale-id", {"op": "stale"}) if index == 0 else echo(request, index)

    # No retries: a client that did not resend at once on the stale reply would get no answer
    # and raise DeadlineExceeded when its (generous) timeout ran out, so the echoed body and the
    # two identical requests show the immediate resend, whatever the machine's speed.
    with FakeServer(stale_first) as server, Client(server.address, timeout_s=30.0, retries=0) as client:
        body = client.call("ping")
    assert body["op"] == "ping"
    assert len(server.requests) == 2 and server.requests[0] == server.requests[1]


def test_no_reply_after_all_retries_is_deadline_exceeded():
    with FakeServer(kind=zmq.ROUTER) as server, Client(server.address, timeout_s=0.1, retries=2) as client:
        with pytest.raises(errors.DeadlineExceeded) as caught:
            client.call("ping")
        deadline = time.monotonic() + 5.0  # the fake server's thread records the last try a moment later
        while len(server.requests) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert caught.value.retryable
    assert len(server.requests) == 3 and len({r["id"] for r in server.requests}) == 1


@pytest.mark.parametrize("code, cls", [("NOT_FOUND", errors.NotFound), ("INVALID_ARGUMENT", errors.InvalidArgument),
                                       ("RESOURCE_EXHAUSTED", errors.ResourceExhausted),
                                       ("CANCELLED", errors.Cancelled), ("REPLY_EVICTED", errors.ReplyEvicted)])
def test_error_replies_raise_their_typed_exception(code, cls):
    def refuse(request, index):
        return reply_error(request["id"], {"code": code, "message": "no such thing", "retryable": cls.retryable})

    with FakeServer(refuse) as server, Client(server.address, timeout_s=2.0) as client:
        with pytest.raises(cls, match="no such thing") as caught:
            client.job_status("j-1")
    assert caught.value.code == code and caught.value.retryable == cls.retryable
    assert len(server.requests) == 1  # errors are answers: never retried


def test_an_error_about_an_unreadable_frame_is_raised_not_discarded():
    def unreadable(request, index):
        return reply_error(None, {"code": "INVALID_ARGUMENT", "message": "not msgpack", "retryable": False})

    with FakeServer(unreadable) as server, Client(server.address, timeout_s=2.0) as client:
        with pytest.raises(errors.InvalidArgument, match="not msgpack"):
            client.hello()


def test_a_large_replys_arrays_are_the_servers_writable_and_outlive_the_message():
    """The client decodes straight from ZeroMQ's message (issue 21): what it returns owns its
    memory, so the next reply, or writing into an array, changes nothing else."""
    def images(request, index):
        body = {"obs": {"wrist": encode_array(np.full((256, 256, 3), index, np.uint8)),
                        "depth": encode_array(np.arange(320 * 240, dtype="<f4").reshape(320, 240) + index)}}
        return reply_ok(request["id"], body)

    with FakeServer(images) as server, Client(server.address, timeout_s=5.0) as client:
        first = client.call("ping")["obs"]
        second = client.call("ping")["obs"]
    assert first["wrist"].dtype == np.uint8 and first["wrist"].shape == (256, 256, 3)
    assert (first["wrist"] == 0).all() and (second["wrist"] == 1).all()
    assert np.array_equal(first["depth"] + 1, second["depth"])
    for array in (*first.values(), *second.values()):
        assert array.flags.writeable and array.flags.owndata
    first["wrist"][:] = 7
    assert (second["wrist"] == 1).all()


def test_requests_are_v1_envelopes_with_unique_ids_and_no_nil_options():
    with FakeServer() as server, Client(server.address, name="probe") as client, Client(server.address) as other:
        client.hello()
        client.open_session(TASK, 12, 0)
        client.step("s-1", [0.0, 0.5, 0, 0, 0, 0])
        other.ping()
    hello, opened, step, _ping = server.requests
    assert hello == {"v": 1, "id": hello["id"], "op": "hello", "body": {"client": "probe", "protocol": "1.0"}}
    assert opened["body"] == {"task": TASK, "offset": 12, "pair": 0}
    assert step["session"] == "s-1" and step["body"]["action"]["dtype"] == "<f4"
    assert step["body"]["action"]["shape"] == [6]
    ids = [r["id"].split("-") for r in server.requests]
    assert all(re.fullmatch(r"[0-9a-f]{16}", prefix) for prefix, _ in ids)
    assert ids[:3] == [[ids[0][0], str(n)] for n in (1, 2, 3)]
    assert ids[3] == [ids[3][0], "1"] and ids[3][0] != ids[0][0]


# --- against the real server ----------------------------------------------------------------



def test_hello_reports_protocol_and_limits(client):
    hello = client.hello()
    assert hello["server"] == "contactworld-pybullet" and hello["protocol"] == "1.0"
    assert {"max_message_bytes", "upload_chunk_bytes", "max_upload_bytes", "max_sessions",
            "idle_timeout_s"} <= set(hello["limits"])
    assert {"hello", "open", "step", "submit"} <= set(hello["ops"])


def test_list_tasks_and_benchmark_info_agree(client):
    tasks = client.list_tasks()["tasks"]
    assert len(tasks) == 12 and TASK in {t["id"] for t in tasks}
    info = client.benchmark_info()
    assert info["offsets"] == [12, 24, 36, 48] and set(info["tasks"]) == {t["id"] for t in tasks}
    spec = client.task_spec(TASK, ["pointcloud"])
    assert spec["action"]["shape"] == [6] and set(spec["observation"]) == {"pointcloud"}


def test_unknown_task_is_not_found(client):
    with pytest.raises(errors.NotFound):
        client.task_spec("no_such_task")
    with pytest.raises(errors.NotFound):
        client.open_session("no_such_task", 12, 0)


def test_an_unknown_op_is_unimplemented_over_a_raw_socket(live_server):
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(live_server.address)
    try:
        sock.send(pack(request("frobnicate", request_id="raw-unimplemented-1")))
        assert sock.poll(10_000), "no reply"
        reply = unpack(sock.recv())
    finally:
        sock.close()
    assert reply["ok"] is False and reply["id"] == "raw-unimplemented-1"
    assert reply["error"]["code"] == "UNIMPLEMENTED" and reply["error"]["retryable"] is False


def test_unknown_op_raises_unimplemented_through_the_client(client):
    with pytest.raises(errors.Unimplemented):
        client.call("frobnicate")


def test_zero_policy_episode_runs_to_its_budget_truncated_and_close_leaves_the_record(client):
    env = RemoteEnv(client, TASK, 12, 0)
    assert env.budget == 15 and env.action_shape == (6,)
    assert env.modalities == ["pointcloud", "tactile_force_field_right"]
    obs, info = env.reset()
    assert obs["pointcloud"].shape == (1024, 6) and obs["pointcloud"].dtype == np.float32
    assert set(info["goal_obs"]) == set(obs) and info["budget"] == 15
    zero = np.zeros(6, np.float32)
    with pytest.raises(errors.InvalidArgument):
        env.step(np.zeros(3, np.float32))  # wrongly sized: refused and not stepped
    with pytest.raises(errors.InvalidArgument):
        env.step([np.nan, 0, 0, 0, 0, 0])
    steps = terminated = truncated = 0
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(zero)
        steps += 1
        assert info["t"] == steps and reward == float(terminated)
    assert steps == 15 or terminated
    assert truncated == (not terminated)  # the budget is the episode's time limit: spent without success
    assert set(info["errors"]) == {"object_position_m", "object_orientation_deg", "ee_position_m",
                                   "ee_orientation_deg"}
    with pytest.raises(errors.FailedPrecondition):
        env.step(zero)  # after done
    assert env.close() is None  # Gymnasium's close; the record stays on the environment
    record = env.record
    assert record["task"] == TASK and record["offset"] == 12 and record["pair"] == 0
    assert record["steps"] == steps and record["success"] == bool(terminated)
    assert record["truncated"] == truncated  # one meaning: the step reply's and the record's
    env.close()
    assert env.record is record  # closing again sends nothing and keeps the record
    assert len(record["actions"]) == steps
    assert record["planning_cost"] is None
    assert record["final_errors"] == pytest.approx(info["errors"])
    with pytest.raises(errors.NotFound):
        client.step(env.session, zero)


def test_remote_env_has_the_local_envs_spaces_and_step_meaning(client):
    """Spaces equal the local env's Boxes; the step tuple and info keys mean what they mean
    locally (the local env replayed from the same pair is the independent truth)."""
    from cw_server import make_env
    from cw_server.data.pairs import load_pairs
    from cw_server.sim.state import SimState

    modalities = ["pointcloud", "wrist"]
    local = make_env(TASK, modalities=modalities, seed=0)
    try:
        with RemoteEnv(client, TASK, 12, 0, modalities=modalities) as env:
            for key in modalities:
                box, remote = local.observation_space[key], env.observation_space[key]
                assert remote.shape == box.shape and remote.dtype == box.dtype, key
                np.testing.assert_array_equal(remote.low, box.low)
                np.testing.assert_array_equal(remote.high, box.high)
            np.testing.assert_array_equal(env.action_space.low, local.action_space.low)
            np.testing.assert_array_equal(env.action_space.high, local.action_space.high)
            assert env.action_space.shape == local.action_space.shape == env.action_shape
            env.action_space.seed(0)
            assert env.action_space.contains(env.action_space.sample())
            assert not env.action_space.contains(np.full(6, 2.0, np.float32))
            with pytest.raises(errors.InvalidArgument, match="options"):
                env.reset(options={"state": None})
            seeded, _ = env.reset(seed=1)  # seeds np_random; the pair has no randomness to draw
            obs, info = env.reset(seed=0, options={})
            assert env.observation_space.contains(obs)
            assert all(np.array_equal(seeded[key], obs[key]) for key in obs)
            pair = load_pairs(TASK).with_offset(12)[0]
            local.reset(options={"state": SimState.from_vector(pair.initial_state, like=local.get_state()),
                                 "goal": pair.goal})
            zero = np.zeros(6, np.float32)
            for _ in range(env.budget):
                obs, reward, terminated, truncated, info = env.step(zero)
                _, local_reward, local_terminated, _, local_info = local.step(zero)
                assert (reward, terminated) == (local_reward, local_terminated)
                assert set(info) == {"t", "errors", "success"} == set(local_info) - {"object_pose", "ee_pose"}
                assert info["success"] == local_info["success"]
                if terminated or truncated:
                    break
            # the pair's budget is the benchmark's time limit: spent without success, truncated
            assert truncated == (not terminated) and info["t"] <= env.budget
    finally:
        local.close()


def test_stepping_before_reset_is_failed_precondition(client):
    with RemoteEnv(client, TASK, 12, 0) as env:
        with pytest.raises(errors.FailedPrecondition):
            env.step(np.zeros(6, np.float32))  # refused here: no session is open yet
        env.connect()
        with pytest.raises(errors.FailedPrecondition):
            env.step(np.zeros(6, np.float32))  # refused by the server: open, never reset
        assert client.ping(env.session)["session"]["t"] == 0
    assert env.closed and env.record is None  # no episode was played


def test_a_repeated_step_id_is_answered_from_the_cache_without_stepping_again(client, live_server):
    with RemoteEnv(client, TASK, 12, 0) as env:
        env.reset()
        sock = zmq.Context.instance().socket(zmq.REQ)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(live_server.address)
        frame = pack(request("step", {"action": [0.0] * 6}, request_id=client.next_id(), session=env.session))
        replies = []
        try:
            for _ in range(2):
                sock.send(frame)
                assert sock.poll(30_000), "no reply"
                replies.append(msgpack.unpackb(sock.recv()))
        finally:
            sock.close()
        assert replies[0]["ok"] and replies[0]["body"]["t"] == 1
        assert replies[1] == replies[0]
        assert client.ping(env.session)["session"]["t"] == 1
