"""CURVE authentication, ownership, quotas and the audit log on a real server over loopback.

Keys are made with `cw-server keys new`; the server runs with `--auth DIR --config TOML`.
Users: alice and bob (plain), root (admin); eve holds a key the server does not know.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
import zmq.auth

from cw_client.client import Client
from cw_client.shared.errors import NotFound, ResourceExhausted
from cw_client.shared.protocol import pack, request
from cw_server.cli.main import main as server_cli
from tests.c_client.test_c_client import cw_episode  # noqa: F401 - the built C client, a fixture
from tests.js_client.test_js_client import run_episode
from tests.live_server import LiveServer, free_port
from tests.service.wire import TASK, Episode, Raw, expect_error, new_id, reference_tar, upload, wait_job

pytestmark = pytest.mark.timeout(300)

CONFIG = """
admins = ["root"]
[limits]
max_seeds = 4
[quotas]
sessions = 1
upload_bytes_per_day = 3_000_000
[user_quotas.alice]
sessions = 2
submissions_per_task_per_day = 1
upload_bytes_per_day = 10_000_000
[user_quotas.bob]
upload_bytes_per_day = 1_000
"""
NO_REPLY_MS = 2_000


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    """{name: (public, secret)} made by `cw-server keys new`, plus the folders."""
    root = tmp_path_factory.mktemp("keys")
    auth, mine = root / "auth", root / "clients"
    assert server_cli(["keys", "new", "server", "--dir", str(auth)]) == 0
    for name in ("alice", "bob", "root", "eve"):
        assert server_cli(["keys", "new", name, "--dir", str(mine)]) == 0
        if name != "eve":
            (auth / "users").mkdir(mode=0o700, exist_ok=True)
            shutil.copy(mine / f"{name}.key", auth / "users" / f"{name}.key")
    pairs = {name: zmq.auth.load_certificate(str(mine / f"{name}.key_secret"))
             for name in ("alice", "bob", "root", "eve")}
    pairs["server"] = zmq.auth.load_certificate(str(auth / "server.key_secret"))
    (root / "server.toml").write_text(CONFIG)
    return {"pairs": pairs, "auth": auth, "clients": mine, "config": root / "server.toml"}


@pytest.fixture(scope="module")
def server(keys, tmp_path_factory):
    state = tmp_path_factory.mktemp("auth_state")
    with LiveServer(state, "--auth", str(keys["auth"]), "--config", str(keys["config"]), "--spare-workers", "0",
                    "--job-threads", "1", curve=curve(keys, "root")) as live:
        yield live


def curve(keys, name: str, server_pair: str = "server") -> tuple:
    return keys["pairs"][server_pair][0], keys["pairs"][name]


def as_user(server, keys, name: str) -> Raw:
    return Raw(server.address, curve=curve(keys, name))


def no_reply(address: str, curve_options: tuple | None) -> bool:
    with Raw(address, curve=curve_options) as raw:
        raw.send_bytes(pack(request("hello", request_id=new_id("h"))))
        return raw.receive_frame(NO_REPLY_MS) is None


# --- who gets through --------------------------------------------------------------------

def test_known_keys_are_served_as_their_user(server, keys):
    for name, admin in (("alice", False), ("bob", False), ("root", True)):
        with as_user(server, keys, name) as raw:
            hello = raw.ok("hello")
        assert (hello["user"], hello["admin"], hello["authenticated"]) == (name, admin, True)
    assert hello["limits"]["max_seeds"] == 4


@pytest.mark.parametrize("who", ["unknown-key", "wrong-server-key", "no-curve"])
def test_a_wrong_or_unknown_key_gets_no_service(server, keys, who):
    options = {"unknown-key": curve(keys, "eve"), "wrong-server-key": curve(keys, "alice", server_pair="bob"),
               "no-curve": None}[who]
    assert no_reply(server.address, options)
    with as_user(server, keys, "alice") as raw:
        assert raw.ok("ping")["time"] > 0  # and the server serves the others on


def test_the_client_library_speaks_curve(server, keys):
    with Client(server.address, server_key=keys["auth"] / "server.key", client_key=keys["clients"] / "alice.key_secret",
                timeout_s=10) as client:
        assert client.hello()["user"] == "alice"
        with pytest.raises(NotFound):
            client.job_status("j-000000000000")


# --- ownership ---------------------------------------------------------------------------

def test_a_session_is_its_owners(server, keys):
    alice = Episode(server.address, pair=0, curve=curve(keys, "alice"))
    try:
        alice.reset()
        alice.step()
        with as_user(server, keys, "bob") as bob:
            for op, body in (("ping", None), ("step", {"action": [0.0] * 6}), ("reset", None), ("close", None)):
                expect_error(bob.call(op, body, session=alice.token), "NOT_FOUND")
            # a reply alice's session cached is no one else's either
            frame = pack(request("step", {"action": [0.0] * 6}, request_id="same", session=alice.token))
            expect_error(bob.exchange(frame), "NOT_FOUND")
        with as_user(server, keys, "root") as root:
            assert root.ok("ping", session=alice.token)["session"]["t"] == 1  # admins see all
        assert alice.server_t() == 1, "bob's requests changed alice's session"
        alice.step()
    finally:
        alice.close()
        alice.raw.close()


def test_an_upload_and_a_job_are_their_owners_and_results_follow_publishing(server, keys):
    with as_user(server, keys, "alice") as alice, as_user(server, keys, "bob") as bob, \
            as_user(server, keys, "root") as root:
        upload_id = upload(alice, reference_tar())
        for op, body in (("upload_chunk", {"upload": upload_id, "offset": 0, "data": b"x"}),
                         ("upload_abort", {"upload": upload_id}),
                         ("submit", {"upload": upload_id, "task": TASK, "pairs_per_offset": 1, "offsets": [12]})):
            expect_error(bob.call(op, body), "NOT_FOUND")
        job = alice.ok("submit", {"upload": upload_id, "task": TASK, "pairs_per_offset": 1, "offsets": [12]},
                       timeout_ms=120_000)["job"]
        for op in ("job_status", "job_result", "cancel", "publish", "unpublish"):
            expect_error(bob.call(op, {"job": job}), "NOT_FOUND")
        assert wait_job(alice, job)["state"] == "done"
        assert [r["job"] for r in alice.ok("results")["results"]] == [job]
        assert bob.ok("results")["results"] == []  # unpublished: its owner's only
        assert [r["job"] for r in root.ok("results")["results"]] == [job]
        assert alice.ok("publish", {"job": job}) == {"job": job, "published": True}
        (entry,) = bob.ok("results")["results"]
        assert (entry["job"], entry["owner"], entry["published"]) == (job, "alice", True)
        expect_error(bob.call("job_result", {"job": job}), "NOT_FOUND")  # published lists, it does not share
        alice.ok("unpublish", {"job": job})
        assert bob.ok("results")["results"] == []
        # the submission quota (1 per task per day for alice) now refuses, with when it frees
        second = upload(alice, reference_tar())
        error = expect_error(alice.call("submit", {"upload": second, "task": TASK, "pairs_per_offset": 1,
                                                   "offsets": [12]}), "RESOURCE_EXHAUSTED")
        assert error["retryable"] is True and 86_000 < error["retry_after_s"] <= 86_400
        alice.ok("upload_abort", {"upload": second})


def test_session_less_replies_are_per_user(server, keys):
    with as_user(server, keys, "alice") as alice, as_user(server, keys, "bob") as bob:
        assert "ops" in alice.ok("hello", request_id="shared-id")
        assert "tasks" in bob.ok("list_tasks", request_id="shared-id")


# --- quotas ------------------------------------------------------------------------------

def test_the_session_quota_refuses_and_frees_again(server, keys):
    first = Episode(server.address, pair=0, curve=curve(keys, "bob"))
    with as_user(server, keys, "bob") as bob:
        error = expect_error(bob.call("open", {"task": TASK, "offset": 12, "pair": 1}), "RESOURCE_EXHAUSTED")
        assert error["retryable"] is True and "sessions" in error["message"]
        first.close()
        second = bob.ok("open", {"task": TASK, "offset": 12, "pair": 1}, timeout_ms=120_000)
        bob.ok("close", session=second["session"])
    first.raw.close()


def test_the_upload_quota_refuses_with_the_time_until_it_frees(server, keys):
    with as_user(server, keys, "bob") as bob:
        first = bob.ok("upload_begin", {"size": 600, "sha256": "0" * 64})["upload"]
        error = expect_error(bob.call("upload_begin", {"size": 600, "sha256": "0" * 64}), "RESOURCE_EXHAUSTED")
        assert error["retryable"] is True and 86_000 < error["retry_after_s"] <= 86_400
        bob.ok("upload_abort", {"upload": first})
    with Client(server.address, server_key=keys["auth"] / "server.key", client_key=keys["clients"] / "bob.key_secret",
                timeout_s=10) as client:
        with pytest.raises(ResourceExhausted) as raised:
            client.upload_begin(600, "0" * 64)
        assert raised.value.retryable and raised.value.retry_after_s > 86_000


# --- the audit log -----------------------------------------------------------------------

def test_the_audit_log_records_who_did_what_with_the_outcome(server, keys):
    lines = [json.loads(line) for line in (server.state_dir / "audit.jsonl").read_text().splitlines()]
    assert all({"time", "user", "op", "outcome"} <= set(line) for line in lines)
    opened = [line for line in lines if line["op"] == "open" and line["outcome"] == "ok"]
    assert {line["user"] for line in opened} >= {"alice", "bob"}
    assert any(line["user"] == "bob" and line["op"] == "close" and line["outcome"] == "NOT_FOUND" for line in lines)
    assert any(line["user"] == "alice" and line["op"] == "submit" and line["outcome"] == "ok" and "job" in line
               for line in lines)
    assert any(line["user"] == "bob" and line["op"] == "open" and line["outcome"] == "RESOURCE_EXHAUSTED"
               for line in lines)


# --- binding -----------------------------------------------------------------------------

def test_a_public_bind_without_auth_is_refused(tmp_path):
    result = subprocess.run([sys.executable, "-m", "cw_server.cli.main", "serve", "--bind",
                             f"tcp://0.0.0.0:{free_port()}", "--state-dir", str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "refusing to bind" in result.stderr and "--auth" in result.stderr and "--insecure" in result.stderr


# --- the `cw` command line finds server and keys without --server ------------------------

def test_cw_reads_the_server_and_keys_from_the_environment(server, keys, monkeypatch, capsys):
    from cw_client.cli import main as cw

    monkeypatch.setenv("CW_CONFIG", str(keys["clients"] / "absent.toml"))
    monkeypatch.setenv("CW_SERVER", server.address)
    monkeypatch.setenv("CW_KEY", str(keys["clients"] / "alice.key_secret"))
    monkeypatch.setenv("CW_SERVER_KEY", str(keys["auth"] / "server.key"))
    assert cw(["tasks"]) == 0
    assert TASK in capsys.readouterr().out
    monkeypatch.setenv("CW_KEY", str(keys["clients"] / "eve.key_secret"))  # a key the server does not know
    assert cw(["tasks", "--timeout", "1"]) == 2
    assert "nothing answers at" in capsys.readouterr().err


def test_cw_reads_them_from_a_config_file(server, keys, monkeypatch, capsys):
    from cw_client.cli import main as cw

    config = keys["clients"] / "cw.toml"
    config.write_text(f'server = "{server.address}"\nkey = "{keys["clients"] / "bob.key_secret"}"\n'
                      f'server_key = "{keys["pairs"]["server"][0].decode()}"\n')
    for name in ("CW_SERVER", "CW_KEY", "CW_SERVER_KEY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("CW_CONFIG", str(config))
    assert cw(["results"]) == 0


# --- the C and Node.js clients take the same keys ----------------------------------------

def curve_env(keys, name: str) -> dict:
    return {**os.environ, "CW_KEY": str(keys["clients"] / f"{name}.key_secret"),
            "CW_SERVER_KEY": str(keys["auth"] / "server.key"), "CW_TIMEOUT_MS": "3000", "CW_RETRIES": "0"}


def test_the_c_client_plays_an_episode_over_curve(server, keys, cw_episode):  # noqa: F811 - the fixture imported above
    played = subprocess.run([str(cw_episode), server.address, TASK, "12", "0", "zero"], capture_output=True,
                            text=True, timeout=240, env={**curve_env(keys, "alice"), "CW_TIMEOUT_MS": "120000"})
    assert played.returncode == 0, played.stderr
    assert "episode record:" in played.stdout
    refused = subprocess.run([str(cw_episode), server.address, TASK, "12", "0"], capture_output=True, text=True,
                             timeout=60, env=curve_env(keys, "eve"))
    assert refused.returncode != 0 and "DEADLINE_EXCEEDED" in refused.stderr


@pytest.mark.skipif(shutil.which("node") is None, reason="Node.js is not installed")
def test_the_node_client_plays_an_episode_over_curve(server, keys):
    env = {k: v for k, v in curve_env(keys, "alice").items() if k != "CW_TIMEOUT_MS"}
    played = run_episode(server.address, TASK, "12", "0", **env)
    assert played.returncode == 0, played.stderr
    assert json.loads(played.stdout.splitlines()[-1].removeprefix("episode record: "))["steps"] == 15
    refused = run_episode(server.address, TASK, "12", "0", **curve_env(keys, "eve"))
    assert refused.returncode != 0 and "DEADLINE_EXCEEDED" in refused.stderr
