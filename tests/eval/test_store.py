"""The results store: one row per episode, never duplicated, never replaced; entries that
only a comparable leaderboard ranks together."""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import sqlite3

import pytest

from cw_client.shared import leaderboard
from cw_client.shared.metrics import ERROR_FIELDS, summarise_episodes
from cw_client.shared.vocabulary import SUBMISSION_KINDS
from cw_server.data.pairs import BUDGETS, OFFSETS, read_manifest
from cw_server.eval.spec import full_slice
from cw_server.eval.store import JobRecord, ResultStore, StoreError, Submission

TASK = "insertion_usb"
VERSION = read_manifest()["benchmark_version"]
COUNTS = {str(o): int(n) for o, n in read_manifest()["tasks"][TASK]["pairs_per_offset"].items()}


def record(offset: int, pair: int, seed: int, success: bool) -> dict:
    errors = {key: 0.005 if success else 0.03 for key in ERROR_FIELDS}
    return {"task": TASK, "pair": pair, "offset": offset, "budget": BUDGETS[offset], "seed": seed,
            "steps": 4 if success else BUDGETS[offset], "success": success, "steps_to_success": 4 if success else None,
            "truncated": False, "initial_errors": {key: 0.03 for key in ERROR_FIELDS}, "final_errors": errors,
            "hard": pair % 2 == 0, "sim_fault": None, "planning_cost": None, "plan_ms_median": None, "actions": []}


def job(job_id: str, pairs: dict[str, list[int]], seeds=(0,)) -> JobRecord:
    return JobRecord(id=job_id, task=TASK, benchmark_version=VERSION, offsets=tuple(int(o) for o in pairs),
                     pairs=pairs, seeds=tuple(seeds), full=full_slice(TASK, pairs), planner={"baseline": "test"})


def result(store: ResultStore, job_id: str, name: str, pairs: dict[str, list[int]], solved, *,
           kind: str = "checkpoint", finished: str = "2026-01-01T00:00:00+00:00") -> JobRecord:
    """Record a finished job whose episode (offset, pair) is solved when solved(offset, pair)."""
    entry = job(job_id, pairs)
    records = [record(int(o), p, 0, bool(solved(int(o), p))) for o, v in pairs.items() for p in v]
    summary = summarise_episodes(records, submission={"kind": kind, "name": name},
                                 benchmark={"version": VERSION, "task": TASK, "offsets": list(entry.offsets),
                                            "pairs_per_offset": None, "pairs": pairs})
    store.record_result(entry, Submission(kind=kind, name=name, modalities=("pointcloud",)), summary,
                        created=finished, finished=finished)
    return entry


FULL = {str(o): list(range(COUNTS[str(o)])) for o in OFFSETS}
TINY = {"12": [0, 1]}


@pytest.fixture
def store(tmp_path):
    with ResultStore(tmp_path / "results.sqlite") as opened:
        yield opened


def test_the_database_is_in_wal_mode_with_the_schema(store):
    assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    tables = {r[0] for r in store.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {"submissions", "jobs", "episodes", "summaries"} <= tables


def test_a_retried_chunk_adds_no_episode_twice(store, tmp_path):
    store.open_job(job("j-1", {"12": [0, 1, 2]}, seeds=(0, 1)), Submission(kind="baseline", name="zero"), created="t")
    chunk = [record(12, 0, 0, False), record(12, 1, 0, True)]
    assert store.add_episodes("j-1", chunk) == 2
    assert store.add_episodes("j-1", chunk) == 0  # the same chunk again (a retry after a crash)
    changed = [{**chunk[0], "success": True}]
    assert store.add_episodes("j-1", changed) == 0  # and a stored episode is never replaced
    assert store.episodes("j-1") == chunk
    with pytest.raises(sqlite3.IntegrityError):  # the key is UNIQUE in the schema itself, not only in the code
        store.db.execute("INSERT INTO episodes VALUES ('j-1', 12, 0, 0, '{}')")
    assert store.episode_keys("j-1") == {(12, 0, 0), (12, 1, 0)}


def test_a_chunk_with_one_bad_record_writes_nothing(store):
    store.open_job(job("j-1", {"12": [0, 1]}), Submission(kind="baseline", name="zero"), created="t")
    for bad in (record(24, 0, 0, False), record(12, 5, 0, False), record(12, 0, 3, False)):
        with pytest.raises(StoreError, match="not part of job"):
            store.add_episodes("j-1", [record(12, 0, 0, False), bad])
    assert store.episodes("j-1") == []
    with pytest.raises(StoreError, match="no job"):
        store.add_episodes("j-unknown", [record(12, 0, 0, False)])


def test_a_summary_needs_every_episode_of_its_job(store):
    entry = job("j-1", {"12": [0, 1]})
    store.open_job(entry, Submission(kind="baseline", name="zero"), created="t")
    store.add_episodes("j-1", [record(12, 0, 0, True)])
    partial = summarise_episodes(store.episodes("j-1"), submission={}, benchmark={})
    with pytest.raises(StoreError, match="lacks 1 episodes"):
        store.finish("j-1", partial, finished="t")
    assert store.entries() == [] and not store.has_summary("j-1")


def test_reopening_a_job_id_with_other_settings_is_refused(store):
    store.open_job(job("b-1", {"12": [0, 1]}), Submission(kind="baseline", name="zero"), created="t")
    assert store.open_job(job("b-1", {"12": [0, 1]}), Submission(kind="baseline", name="zero"), created="t") is False
    with pytest.raises(StoreError, match="other settings"):
        store.open_job(job("b-1", {"12": [0, 1, 2]}), Submission(kind="baseline", name="zero"), created="t")


def test_a_store_survives_reopening_and_recording_a_result_twice_changes_nothing(tmp_path):
    path = tmp_path / "results.sqlite"
    with ResultStore(path) as store:
        result(store, "j-1", "a", TINY, lambda o, p: p == 0)
        first = store.entries()
    with ResultStore(path) as store:
        result(store, "j-1", "a", TINY, lambda o, p: p == 0)
        assert store.entries() == first
        assert store.db.execute("SELECT COUNT(*) FROM submissions").fetchone()[0] == 1
        assert store.summary("j-1")["episodes"] == store.episodes("j-1")


def test_resubmitting_under_a_name_adds_an_entry(store):
    result(store, "j-1", "alice/model", TINY, lambda o, p: False, finished="2026-01-01T00:00:00+00:00")
    result(store, "j-2", "alice/model", TINY, lambda o, p: True, finished="2026-01-02T00:00:00+00:00")
    rows = store.entries()
    assert [(r["job"], r["name"], r["success_rate"]) for r in rows] == [("j-1", "alice/model", 0.0),
                                                                        ("j-2", "alice/model", 1.0)]
    (board,) = leaderboard.boards(rows)
    assert [(e["rank"], e["job"]) for e in board["entries"]] == [(1, "j-2"), (2, "j-1")]


def test_a_tiny_easy_run_is_not_ranked_above_a_full_run_but_listed_apart(store):
    result(store, "j-full", "full", FULL, lambda o, p: p < 30)  # 30 % on every offset
    result(store, "j-weaker", "weaker", FULL, lambda o, p: p < 10)
    result(store, "j-tiny", "tiny", TINY, lambda o, p: True)  # 100 % on 2 pairs of offset 12
    rows = {r["job"]: r for r in store.entries()}
    assert rows["j-full"]["full"] and not rows["j-tiny"]["full"]
    assert rows["j-full"]["pairs"] == COUNTS and rows["j-tiny"]["pairs"] == {"12": 2}
    assert rows["j-full"]["success_rate"] == pytest.approx(0.3) and rows["j-tiny"]["success_rate"] == 1.0
    full, partial = leaderboard.boards(rows.values())
    assert full["full"] and [e["job"] for e in full["entries"]] == ["j-full", "j-weaker"]
    assert not partial["full"] and [e["job"] for e in partial["entries"]] == ["j-tiny"]
    text = leaderboard.table([full, partial]).splitlines()
    assert text.index(next(line for line in text if "j-tiny" in line)) > text.index(
        next(line for line in text if line.startswith("Partial slices"))) > text.index(
        next(line for line in text if "j-weaker" in line))
    assert leaderboard.boards(rows.values(), split="test") == []  # another split shows none of the dev entries


def test_csv_and_json_carry_the_slice_modalities_and_split(store):
    result(store, "j-full", "full", FULL, lambda o, p: p < 30)
    result(store, "j-tiny", "tiny", TINY, lambda o, p: True)
    boards = leaderboard.boards(store.entries())
    lines = list(csv.DictReader(io.StringIO(leaderboard.to_csv(boards))))
    assert [(line["job"], line["rank"], line["full"], line["split"]) for line in lines] == [
        ("j-full", "1", "True", "dev"), ("j-tiny", "1", "False", "dev")]
    assert lines[0]["offsets"] == "12 24 36 48" and lines[0]["pairs"] == f"{COUNTS['12']} pairs per offset"
    assert lines[1]["offsets"] == "12" and lines[1]["pairs"] == "2 pairs per offset"
    assert lines[0]["modalities"] == "pointcloud" and float(lines[0]["success_12"]) == pytest.approx(0.3)
    assert lines[0]["benchmark_version"] == VERSION
    decoded = json.loads(json.dumps({"boards": boards}))
    assert decoded["boards"][1]["entries"][0]["per_offset"] == {"12": 1.0}


def test_a_submission_keeps_its_family_and_a_schema_1_file_is_upgraded_in_place(tmp_path):
    path = tmp_path / "results.sqlite"
    legacy = sqlite3.connect(path)  # the schema 1 submissions table had no family column
    legacy.executescript("CREATE TABLE submissions (id INTEGER PRIMARY KEY, kind TEXT NOT NULL, name TEXT NOT NULL, "
                         "owner TEXT, content_hash TEXT, archive_sha256 TEXT, modalities TEXT NOT NULL, "
                         "latent_dim INTEGER, parameters INTEGER, created TEXT NOT NULL); PRAGMA user_version=1;")
    legacy.close()
    with ResultStore(path) as store:
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == 2
        entry = job("j-1", TINY)
        records = [record(12, p, 0, p == 0) for p in TINY["12"]]
        summary = summarise_episodes(records, submission={"kind": "checkpoint", "name": "touch"},
                                     benchmark={"version": VERSION, "task": TASK, "offsets": [12],
                                                "pairs": TINY, "pair_slice": "contact"})
        store.record_result(entry, Submission(kind="checkpoint", name="touch", family="usb-ablation"), summary,
                            created="t", finished="t")
        result(store, "j-2", "plain", TINY, lambda o, p: True)
        rows = {r["job"]: r for r in store.entries()}
    assert (rows["j-1"]["family"], rows["j-2"]["family"]) == ("usb-ablation", None)
    assert (rows["j-1"]["pair_slice"], rows["j-2"]["pair_slice"]) == ("contact", "paper")
    with ResultStore(path) as store:  # opening an upgraded file again changes nothing
        assert {r["job"]: r["family"] for r in store.entries()} == {"j-1": "usb-ablation", "j-2": None}
    with pytest.raises(StoreError, match="family"):
        Submission(kind="checkpoint", name="x", family="")


def test_the_store_keeps_exactly_the_vocabularys_kinds(tmp_path):
    """The kind column's CHECK is made from cw_client.shared.vocabulary, so a kind the client can
    write is one the store keeps, and a file made before reads the same kinds."""
    with ResultStore(tmp_path / "results.sqlite") as store:
        for kind in SUBMISSION_KINDS:
            store.open_job(job(f"j-{kind}", {"12": [0]}), Submission(kind=kind, name=kind), created="t")
        with pytest.raises(sqlite3.IntegrityError, match="CHECK"):
            store.db.execute("INSERT INTO submissions (kind, name, modalities, created) "
                             "VALUES ('action_stream', 'x', '[]', 't')")
    with pytest.raises(StoreError, match="submission kind"):
        Submission(kind="action_stream", name="x")


CONTACT = {str(o): list(range(COUNTS[str(o)], COUNTS[str(o)] + int(n)))
           for o, n in read_manifest()["tasks"][TASK]["contact_slice"]["pairs_per_offset"].items()}


def test_every_pair_of_the_contact_slice_is_a_complete_slice_and_nothing_less_is():
    assert full_slice(TASK, FULL) and full_slice(TASK, CONTACT)
    assert not full_slice(TASK, {**CONTACT, "48": CONTACT["48"][:-1]})  # one pair short
    assert not full_slice(TASK, {**FULL, "48": CONTACT["48"]})  # offsets of different slices
    assert not full_slice(TASK, {o: FULL[o] + CONTACT[o] for o in FULL})  # both slices at once
    assert not full_slice(TASK, {o: v for o, v in CONTACT.items() if o != "12"})


def test_reopening_a_job_refreshes_whether_it_is_a_complete_slice(store):
    # stores written before complete contact slices counted kept full = 0 for them; a resumed batch fixes it
    stale = dataclasses.replace(job("j-contact", CONTACT), full=False)
    store.open_job(stale, Submission(kind="baseline", name="zero"), created="2026-01-01T00:00:00+00:00")
    assert store.db.execute("SELECT full FROM jobs WHERE id = 'j-contact'").fetchone()[0] == 0
    assert not store.open_job(job("j-contact", CONTACT), Submission(kind="baseline", name="zero"),
                              created="2026-01-02T00:00:00+00:00")
    assert store.db.execute("SELECT full FROM jobs WHERE id = 'j-contact'").fetchone()[0] == 1
