"""`cw` server commands: error reporting offline and over stand-in sockets, then tasks,
play, submit, status and results against the live server."""
from __future__ import annotations

import csv
import io
import json
import subprocess
import sys

import pytest

from cw_client.cli import main
from cw_client.cli_commands.status import progress_text
from cw_client.client import Client
from cw_client.shared.intervals import episode_bootstrap
from cw_client.shared.metrics import summarise_episodes
from cw_client.shared.progress import format_eta
from cw_client.shared.vocabulary import SubmissionKind
from cw_server.paths import ASSETS_DIR
from tests.client.fake_server import FakeServer, scripted
from tests.live_server import free_port


def test_progress_shows_an_eta_while_episodes_remain():
    assert progress_text({"done": 1, "total": 4, "eta_s": 65.4}) == "1/4 episodes, ETA 1m05s"
    assert progress_text({"done": 0, "total": 4, "eta_s": None}) == "0/4 episodes, ETA -"
    assert progress_text({"done": 4, "total": 4, "eta_s": 0.0}) == "4/4 episodes"
    assert progress_text({"done": 0, "total": 2}) == "0/2 episodes"  # a server without ETAs
    assert format_eta(2 * 3600 + 61) == "ETA 2h01m"


def summary_rate(records: list[dict]) -> float:
    return sum(r["success"] for r in records) / len(records)


REFERENCE = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"
TASK = "insertion_usb"


def test_an_unreachable_server_is_one_error_line_and_exit_2():
    result = subprocess.run([sys.executable, "-m", "cw_client.cli", "tasks", "--server",
                             f"tcp://127.0.0.1:{free_port()}", "--timeout", "0.1"], capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.startswith("error: DEADLINE_EXCEEDED: ") and "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1


def test_with_nothing_listening_cw_says_so_within_seconds():
    """The default reply timeout is 30 s with 3 retries (2 minutes); the first-call probe's
    message, within the 60 s this test allows, shows the probe answered, not the retries."""
    result = subprocess.run([sys.executable, "-m", "cw_client.cli", "tasks", "--server",
                             f"tcp://127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "nothing answers at tcp://127.0.0.1:" in result.stderr


def test_a_missing_checkpoint_is_reported_without_a_traceback(tmp_path, capsys):
    assert main(["submit", str(tmp_path / "nothing"), "--task", TASK, "--server", "tcp://127.0.0.1:1"]) == 2
    assert capsys.readouterr().err.startswith("error: NOT_FOUND: no checkpoint")


def test_a_failed_job_under_wait_prints_its_log_tail_and_exits_2(capsys):
    answers = {"upload_begin": lambda body: {"upload": "u-1", "chunk_bytes": 1 << 20},
               "upload_chunk": lambda body: {"upload": "u-1", "received": body["offset"] + len(body["data"])},
               "submit": lambda body: {"job": "j-7", "state": "queued"},
               "job_status": lambda body: {"job": "j-7", "name": "n", "task": TASK, "state": "failed",
                                           "progress": {"done": 0, "total": 1}, "submitted": "t",
                                           "message": "worker died", "log_tail": ["Traceback (server side)"]}}
    with FakeServer(scripted(answers)) as server:
        code = main(["submit", str(REFERENCE), "--task", TASK, "--wait", "--poll", "0.01", "--server", server.address])
    out, err = capsys.readouterr()
    assert code == 2 and out.splitlines()[0] == "j-7"
    assert err.startswith("error: JOB_FAILED: job j-7 failed: worker died") and "Traceback (server side)" in err


# --- against the real server ------------------------------------------------------------------


def test_cw_tasks_lists_the_twelve_tasks(live_server, capsys):
    assert main(["tasks", "--server", live_server.address]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 13 and any(line.startswith(TASK + " ") for line in lines)


def test_cw_play_of_an_unknown_task_is_not_found(live_server, capsys):
    assert main(["play", "--task", "no_such_task", "--policy", "zero", "--server", live_server.address]) == 2
    assert capsys.readouterr().err.startswith("error: NOT_FOUND: ")


def _play(live_server, tmp_path, policy: str) -> dict:
    out = tmp_path / f"{policy}.json"
    assert main(["play", "--task", TASK, "--policy", policy, "--pairs-per-offset", "1", "--offsets", "12",
                 "--seed", "3", "--out", str(out), "--server", live_server.address]) == 0
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def zero_summary(live_server, tmp_path_factory):
    return _play(live_server, tmp_path_factory.mktemp("zero"), "zero")



def test_a_practice_summary_has_a_kind_the_results_store_keeps_and_the_leaderboard_lists(zero_summary, tmp_path):
    """Issue 26: `play_benchmark` (what `cw play` runs) wrote kind "action_stream", which the
    results store refused; it writes "stream", and a summary of the old spelling still loads."""
    from cw_server.eval.store import JobRecord, ResultStore, Submission
    from cw_server.leaderboard.entries import POLICY, Entry
    from cw_server.leaderboard.store_entries import load_store

    submission, benchmark = zero_summary["submission"], zero_summary["benchmark"]
    job = JobRecord(id="practice", task=benchmark["task"], benchmark_version=benchmark["version"],
                    offsets=tuple(benchmark["offsets"]), pairs=benchmark["pairs"], seeds=tuple(zero_summary["seeds"]),
                    full=False)
    with ResultStore.in_state_dir(tmp_path) as store:
        store.record_result(job, Submission(kind=submission["kind"], name=submission["name"]), zero_summary,
                            created="2026-12-21T00:00:00+00:00", finished="2026-12-21T00:00:01+00:00")
        (row,) = store.entries()
    assert row["kind"] == SubmissionKind.STREAM
    (entry,) = load_store(tmp_path).entries
    assert entry.is_policy and entry.column.role == POLICY
    old = {**zero_summary, "submission": {**submission, "kind": "action_stream"}}
    assert Entry.from_summary(old, entry_id="old", modalities=()).kind == SubmissionKind.STREAM

def test_cw_play_writes_a_summary_that_agrees_with_its_records(zero_summary, tmp_path):
    summary = zero_summary
    assert summary["format"] == "contactworld-metrics/1"
    assert summary["submission"] == {"kind": "stream", "name": "zero", "policy": "zero"}
    assert summary["benchmark"]["pairs"] == {"12": [0]} and summary["benchmark"]["offsets"] == [12]
    (record,) = summary["episodes"]
    assert record["offset"] == 12 and record["pair"] == 0 and record["seed"] == 3
    assert record["actions"] == [[0.0] * 6] * record["steps"]
    cell = summary["per_offset"]["12"]
    assert cell["pairs"] == 1 and cell["success_rate"]["mean"] == float(record["success"])
    for key, value in record["final_errors"].items():
        assert cell[key]["mean"] == pytest.approx(value) and summary["overall"][key]["mean"] == pytest.approx(value)
    again = summarise_episodes(summary["episodes"], submission=summary["submission"], benchmark=summary["benchmark"])
    assert {k: v for k, v in summary.items() if k != "provenance"} == again
    provenance = summary["provenance"]
    assert {"client_version", "contactworld_pybullet", "benchmark_version", "checkpoint_sha256", "numpy", "python",
            "started", "finished", "seconds"} <= set(provenance)
    assert provenance["checkpoint_sha256"] is None and provenance["seconds"] > 0
    assert provenance["benchmark_version"] == summary["benchmark"]["version"]
    assert not list(tmp_path.parent.glob(".*.tmp"))


def test_random_and_zero_policies_give_different_records(live_server, tmp_path, zero_summary, capsys):
    random_record = _play(live_server, tmp_path, "random")["episodes"][0]
    zero_record = zero_summary["episodes"][0]
    assert random_record["actions"] != zero_record["actions"]
    assert random_record["final_errors"] != zero_record["final_errors"]
    assert all(-1.0 <= a <= 1.0 for action in random_record["actions"] for a in action)
    out = capsys.readouterr().out
    assert "offset 12 pair   0:" in out and "    all " in out


def test_cw_submit_wait_then_status_and_results(live_server, capsys):
    assert main(["submit", str(REFERENCE), "--task", TASK, "--pairs-per-offset", "1", "--offsets", "12",
                 "--name", "cli-reference", "--wait", "--poll", "0.2", "--server", live_server.address]) == 0
    lines = capsys.readouterr().out.splitlines()
    job = lines[0]
    assert any(line == f"{job}: done 1/1 episodes" for line in lines)
    assert any(line.split()[:2] == ["12", "1"] for line in lines)  # the table's offset row
    assert main(["status", job, "--server", live_server.address]) == 0
    status = capsys.readouterr().out
    assert "state      done" in status and "1/1 episodes" in status
    assert main(["results", "--server", live_server.address]) == 0
    lines = capsys.readouterr().out.splitlines()
    with Client(live_server.address) as client:  # the hard-pair rate, recomputed from the job's records
        records = client.job_result(job)["summary"]["episodes"]
    hard = [r["success"] for r in records if r["hard"]]
    expected_hard = "-" if not hard else f"{100 * sum(hard) / len(hard):.1f}%"
    row = next(line for line in lines if job in line)
    title = lines[max(i for i, line in enumerate(lines[:lines.index(row)]) if line.startswith(TASK + " "))]
    assert "split dev" in title and "offsets 12 " in title and "1 pair per offset" in title
    assert "(partial slice)" in title and "Partial slices" in "\n".join(lines[:lines.index(title)])
    assert lines[lines.index(title) + 1].split()[:8] == ["rank", "name", "kind", "modalities", "success", "interval",
                                                         "hard", "contact"]
    name, kind, modalities, success, interval, hard_text, contact_text = row.split()[1:8]
    assert (name, kind, modalities, hard_text) == ("cli-reference", "checkpoint",
                                                   "pointcloud+tactile_force_field_right", expected_hard)
    low, high = episode_bootstrap(records)  # the records name their held-out episode
    assert interval == f"{100 * low:.0f}-{100 * high:.0f}%"
    assert contact_text == "-"  # the v3 pair files carry no contact label: unknown, not 0 %
    assert success == f"{100 * summary_rate(records):.1f}%"

    assert main(["results", "--json", "--server", live_server.address]) == 0
    boards = json.loads(capsys.readouterr().out)["boards"]
    board = next(b for b in boards if any(e["job"] == job for e in b["entries"]))
    entry = next(e for e in board["entries"] if e["job"] == job)
    assert (board["split"], board["offsets"], board["pairs"], board["full"]) == ("dev", [12], {"12": 1}, False)
    assert entry["modalities"] == ["pointcloud", "tactile_force_field_right"] and entry["kind"] == "checkpoint"
    assert len(entry["content_hash"]) == 64 and entry["planner"]["seeds"] == [0]

    assert main(["results", "--csv", "--server", live_server.address]) == 0
    (line,) = [r for r in csv.DictReader(io.StringIO(capsys.readouterr().out)) if r["job"] == job]
    assert (line["split"], line["offsets"], line["pairs"], line["full"]) == ("dev", "12", "1 pair per offset", "False")
    assert line["name"] == "cli-reference" and line["modalities"] == "pointcloud+tactile_force_field_right"

    assert main(["results", "--split", "test", "--server", live_server.address]) == 0
    assert capsys.readouterr().out.strip() == "no finished results"


def test_a_former_command_name_still_runs_its_command():
    from cw_client.shared.dispatch import Command, build_parser, run

    ran = []
    commands = {"prediction-error": Command("help", lambda parser: parser.add_argument("--n", type=int),
                                            lambda args: ran.append(args.n) or 0, aliases=("rollout-eval",))}
    parser = build_parser("prog", "test", "0", commands)
    assert run(parser, ["rollout-eval", "--n", "3"]) == 0 and run(parser, ["prediction-error", "--n", "4"]) == 0
    assert ran == [3, 4]


def test_the_readme_names_every_cw_command():
    from pathlib import Path

    from cw_client.cli import COMMANDS

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert [name for name in COMMANDS if f"`cw {name}" not in readme] == []
