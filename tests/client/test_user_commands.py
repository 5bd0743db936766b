"""What a user of a CURVE server does without reading the source, over real sockets: a
`Client()` that finds server and keys itself, connection options before or after the
command, a silence that says which key to set, and the job commands `publish`,
`unpublish`, `fetch` and `cancel` (users alice and bob; eve holds a key the server does
not know)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cw_client.cli import main
from cw_client.client import NO_KEY_HINT, WRONG_KEY_HINT, Client
from cw_client.jobs import play_scored
from cw_client.settings import FIELDS, Settings
from cw_client.shared.errors import DeadlineExceeded, NotFound
from cw_server.cli.main import main as server_cli
from cw_server.paths import ASSETS_DIR
from tests.live_server import LiveServer, free_port

pytestmark = pytest.mark.timeout(300)

TASK = "insertion_usb"
REFERENCE = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"


@pytest.fixture(scope="module")
def keys(tmp_path_factory) -> dict[str, Path]:
    """name -> NAME.key_secret, and "server" -> the server's public server.key."""
    root = tmp_path_factory.mktemp("keys")
    auth, mine = root / "auth", root / "clients"
    assert server_cli(["keys", "new", "server", "--dir", str(auth)]) == 0
    (auth / "users").mkdir(mode=0o700)
    for name in ("alice", "bob", "eve"):
        assert server_cli(["keys", "new", name, "--dir", str(mine)]) == 0
        if name != "eve":
            shutil.copy(mine / f"{name}.key", auth / "users" / f"{name}.key")
    return {"auth": auth, "server": auth / "server.key",
            **{name: mine / f"{name}.key_secret" for name in ("alice", "bob", "eve")}}


@pytest.fixture(scope="module")
def server(keys, tmp_path_factory):
    import zmq.auth

    curve = (zmq.auth.load_certificate(str(keys["server"]))[0], zmq.auth.load_certificate(str(keys["alice"])))
    with LiveServer(tmp_path_factory.mktemp("state"), "--auth", str(keys["auth"]), "--spare-workers", "0",
                    "--job-threads", "1", curve=curve) as live:
        yield live


@pytest.fixture
def as_user(server, keys, monkeypatch, tmp_path):
    """as_user(NAME): from now on this process's environment makes NAME's client, through
    the variables only (no config file); as_user(None) leaves every setting unset."""
    for name in (*FIELDS.values(), "CW_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("CW_CONFIG", str(tmp_path / "absent.toml"))

    def become(name: str | None) -> None:
        if name is None:
            for variable in FIELDS.values():
                monkeypatch.delenv(variable, raising=False)
            return
        monkeypatch.setenv("CW_SERVER", server.address)
        monkeypatch.setenv("CW_KEY", str(keys[name]))
        monkeypatch.setenv("CW_SERVER_KEY", str(keys["server"]))

    return become


# --- finding the server ------------------------------------------------------------------


def test_client_without_arguments_reads_server_and_keys_from_the_config_file(server, keys, as_user, tmp_path,
                                                                            monkeypatch):
    as_user(None)
    config = tmp_path / "cw.toml"
    config.write_text(f'server = "{server.address}"\nkey = "{keys["bob"]}"\nserver_key = "{keys["server"]}"\n')
    monkeypatch.setenv("CW_CONFIG", str(config))
    with Client(timeout_s=60) as client:
        assert any(task["id"] == TASK for task in client.list_tasks()["tasks"])
    # the variable over the file, the argument over the variable
    config.write_text(f'server = "tcp://127.0.0.1:{free_port()}"\nkey = "{keys["bob"]}"\n'
                      f'server_key = "{keys["server"]}"\n')
    monkeypatch.setenv("CW_SERVER", server.address)
    with Client(timeout_s=60) as client:
        client.ping()
    with Client(f"tcp://127.0.0.1:{free_port()}", timeout_s=0.3, retries=0) as client:
        with pytest.raises(DeadlineExceeded):
            client.ping()


def test_connection_options_work_before_and_after_the_command(server, keys, as_user, capsys):
    as_user(None)
    options = ["--server", server.address, "--key", str(keys["alice"]), "--server-key", str(keys["server"])]
    assert main([*options, "tasks"]) == 0
    assert main(["tasks", *options]) == 0
    # one option after the command wins over the same option before it
    assert main(["--server", f"tcp://127.0.0.1:{free_port()}", *options[2:], "tasks", "--server", server.address]) == 0
    out = capsys.readouterr().out
    assert out.count(f"\n{TASK} ") == 3


def test_silence_without_a_key_says_the_server_may_require_one_and_how_to_set_it(server, keys, as_user, capsys):
    as_user(None)
    assert main(["tasks", "--server", server.address, "--timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: DEADLINE_EXCEEDED: nothing answers at {server.address} within 1 s")
    assert NO_KEY_HINT in err and "CW_SERVER_KEY" in err and "CW_KEY" in err and "--server-key" in err
    with Client(server.address, settings=Settings(), timeout_s=0.3, retries=0) as client:
        with pytest.raises(DeadlineExceeded, match="may require a CURVE key"):
            client.ping()
    as_user("eve")  # a key the server does not know: no hint to set one, a question about it
    assert main(["tasks", "--timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert WRONG_KEY_HINT in err and NO_KEY_HINT not in err


# --- job commands ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scored_job(server, keys) -> str:
    """alice's scored zero-policy run of one pair: a finished job of hers."""
    with Client(server.address, server_key=str(keys["server"]), client_key=str(keys["alice"]),
                timeout_s=120) as client:
        summary = play_scored(client, TASK, lambda obs, info: np.zeros(6, np.float32), name="alice-zero",
                              modalities=["pointcloud"], offsets=[12], pairs_per_offset=1)
    return summary["submission"]["job"]


def _listed(job: str) -> bool:
    with Client(timeout_s=60) as client:
        return any(row["job"] == job for row in client.results()["results"])


def test_publish_lists_a_job_for_others_and_unpublish_stops_listing_it(scored_job, as_user, capsys):
    job = scored_job
    as_user("bob")
    assert not _listed(job)
    assert main(["publish", job]) == 2  # not bob's job: as if it did not exist
    assert capsys.readouterr().err.startswith("error: NOT_FOUND: ")
    as_user("alice")
    assert main(["publish", job]) == 0
    assert capsys.readouterr().out == f"job {job}: published (listed for everyone)\n"
    as_user("bob")
    assert _listed(job)
    as_user("alice")
    assert main(["unpublish", job]) == 0
    assert capsys.readouterr().out == f"job {job}: not published\n"
    assert _listed(job)  # still listed to its owner
    as_user("bob")
    assert not _listed(job)


def test_fetch_writes_the_summary_and_one_record_per_episode(scored_job, as_user, capsys, tmp_path):
    job = scored_job
    as_user("alice")
    assert main(["fetch", job, "--out", str(tmp_path / "result")]) == 0
    assert capsys.readouterr().out.endswith("(1 episode records)\n")
    summary = json.loads((tmp_path / "result" / "metrics_summary.json").read_text())
    with Client(timeout_s=60) as client:
        assert summary == client.job_result(job)["summary"]
    records = [json.loads(line) for line in (tmp_path / "result" / "records.jsonl").read_text().splitlines()]
    assert records == summary["episodes"] and records[0]["offset"] == 12 and records[0]["pair"] == 0
    assert summary["submission"]["kind"] == "stream" and summary["submission"]["job"] == job

    assert main(["fetch", job, "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == summary
    assert main(["fetch", job]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"job {job}: alice-zero (stream), {TASK}, dev split, 1 episodes"
    assert lines[1].split()[:3] == ["offset", "pairs", "success"] and lines[-1].split()[:2] == ["all", "1"]
    as_user("bob")
    assert main(["fetch", job]) == 2 and capsys.readouterr().err.startswith("error: NOT_FOUND: ")


def test_cancel_stops_a_queued_job_and_leaves_a_finished_one(scored_job, as_user, capsys):
    as_user("alice")
    assert main(["submit", str(REFERENCE), "--task", TASK, "--pairs-per-offset", "1", "--offsets", "12",
                 "--name", "to-cancel", "--timeout", "120"]) == 0
    job = capsys.readouterr().out.strip()
    assert main(["cancel", job]) == 0
    assert capsys.readouterr().out == f"job {job}: cancelled\n"
    assert main(["status", job]) == 0 and "state      cancelled" in capsys.readouterr().out
    assert main(["fetch", job]) == 2 and capsys.readouterr().err.startswith(f"error: CANCELLED: job {job}")
    assert main(["cancel", scored_job]) == 0  # finished: unchanged
    assert capsys.readouterr().out == f"job {scored_job}: done\n"


def test_upload_abort_frees_an_unfinished_upload(as_user):
    as_user("alice")
    with Client(timeout_s=60) as client:
        began = client.upload_begin(10, "0" * 64)
        client.upload_chunk(began["upload"], 0, b"12345")
        assert client.upload_abort(began["upload"]) == {"upload": began["upload"], "aborted": True}
        with pytest.raises(NotFound):
            client.upload_chunk(began["upload"], 5, b"67890")
        with pytest.raises(NotFound):
            client.upload_abort(began["upload"])
