"""The results store: one embedded SQLite database (WAL) holding every scored result.

`state_dir/results.sqlite` keeps five tables: submissions (what was scored: kind, name,
owner, the checkpoint's content hash, a summary of its config and the ablation family it
declares, if any), jobs (how it was
scored: task, split, benchmark version, offsets, pairs, planner settings, seeds), one row
per episode keyed by (job, offset, pair, seed), the summaries computed from them
(cw_client.shared.metrics, the same code for every kind of submission), and each running
job's progress ({done, total, eta_s}, rewritten as episodes end).

It is the record and the resume point of every evaluation: a server's checkpoint job (its
own process writes here), a scored stream run (its session's process), every job of a
batch and `cw-server evaluate` (a store in its output folder) write their episodes here
as units finish (cw_server.eval.driver), and read back what is stored when they resume.
Several processes write one file at once (the server, its job processes, session
processes, a batch): SQLite in WAL mode lets readers read while one writer writes, every
write is one short `BEGIN IMMEDIATE` transaction (the write lock is taken first, so no
two writers deadlock upgrading a read), and a writer that finds the lock held waits up to
`BUSY_TIMEOUT_S` for it. A process killed mid-transaction leaves nothing of it behind.

Why this shape:
* one row per episode under a UNIQUE key, written in one transaction per finished chunk:
  a killed server or batch loses no committed episode, a retried chunk inserts nothing
  twice (INSERT OR IGNORE), and a resumed run asks the store which episodes it still needs;
* every job is its own entry: a resubmission under a name adds a row, nothing is replaced;
* a job records exactly which pairs it played (`pairs`, and `full` when that is every pair
  of every offset), so a leaderboard can rank only entries that played the same slice;
* a submission may name a `family`: submissions of one family declare themselves an
  ablation (the same model but for its modalities), the only entries a leaderboard
  subtracts from each other for a tactile gain.

Schema version 2 added `submissions.family`; a version 1 file is upgraded in place when
opened (the column is added, NULL for what it held). The `progress` table was added to
version 2 files as they are opened (a new table: readers that do not know it ignore it).

Submission kinds and splits are cw_client.shared.vocabulary's: the kind column's CHECK is made
from `SUBMISSION_KINDS`, so the store refuses exactly the kinds nobody else knows.

Stdlib only (sqlite3, json, and cw_client's `slice_id` and vocabulary, stdlib too): the
server's socket loop opens it without importing torch.
"""
from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cw_client.shared.leaderboard import slice_id
from cw_client.shared.vocabulary import SUBMISSION_KINDS, Split
from cw_server.data.pairs import PAPER_SLICE  # the shipped pairs' slice: what summaries without one played

STORE_FILE = "results.sqlite"
MEMORY = ":memory:"  # a store that lives as long as its connection (an evaluation that writes no folder)
BUSY_TIMEOUT_S = 60.0  # how long a writer waits for another process's write transaction
SCHEMA_VERSION = 2
_KIND_CHECK = ", ".join(f"'{kind}'" for kind in SUBMISSION_KINDS)  # a kind the vocabulary lacks is refused
SCHEMA = """
CREATE TABLE IF NOT EXISTS submissions (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL CHECK (kind IN (""" + _KIND_CHECK + """)),
    name TEXT NOT NULL,
    owner TEXT,
    content_hash TEXT,            -- checkpoint identity: weights and config (cw_server.model.identity)
    archive_sha256 TEXT,          -- the bytes that were uploaded
    modalities TEXT NOT NULL,     -- JSON list
    latent_dim INTEGER,
    parameters INTEGER,
    created TEXT NOT NULL,
    family TEXT                   -- the ablation family it declares; NULL: none
);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    submission INTEGER NOT NULL REFERENCES submissions(id),
    task TEXT NOT NULL,
    split TEXT NOT NULL,
    benchmark_version TEXT NOT NULL,
    offsets TEXT NOT NULL,        -- JSON list, in play order
    pairs_per_offset INTEGER,     -- as requested; NULL: all
    pairs TEXT NOT NULL,          -- JSON {offset: [wire pair indices]}: exactly what is played
    full INTEGER NOT NULL,        -- 1 when `pairs` is every pair of every offset
    planner TEXT NOT NULL,        -- JSON: planner settings, or {"baseline": name}
    seeds TEXT NOT NULL,          -- JSON list
    total INTEGER NOT NULL,       -- episodes the job plays
    published INTEGER NOT NULL DEFAULT 0,
    created TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    job TEXT NOT NULL REFERENCES jobs(id),
    goal_offset INTEGER NOT NULL,
    pair INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    record TEXT NOT NULL,         -- the protocol's episode record (docs/protocol.md section 6)
    UNIQUE (job, goal_offset, pair, seed)
);
CREATE TABLE IF NOT EXISTS summaries (
    job TEXT PRIMARY KEY REFERENCES jobs(id),
    success_rate REAL NOT NULL,
    hard_success_rate REAL,
    per_offset TEXT NOT NULL,     -- JSON {offset: success rate}
    summary TEXT NOT NULL,        -- the metrics summary without its episodes (those are rows)
    finished TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS progress (
    job TEXT PRIMARY KEY REFERENCES jobs(id),
    progress TEXT NOT NULL        -- JSON {done, total, eta_s?}: advisory, rewritten as episodes end
);
"""


class StoreError(ValueError):
    """A write the store refuses: unknown job, an episode outside its job, a clashing job id."""


@dataclass(frozen=True)
class Submission:
    """What was scored."""

    kind: str
    name: str
    owner: str | None = None
    content_hash: str | None = None
    archive_sha256: str | None = None
    modalities: tuple[str, ...] = ()
    latent_dim: int | None = None
    parameters: int | None = None
    family: str | None = None  # an ablation family (see the module docstring)

    def __post_init__(self) -> None:
        if self.kind not in SUBMISSION_KINDS:
            raise StoreError(f"submission kind must be one of {SUBMISSION_KINDS}; got {self.kind!r}")
        if not isinstance(self.name, str) or not self.name:
            raise StoreError("a submission needs a name")
        if self.family is not None and (not isinstance(self.family, str) or not self.family):
            raise StoreError("a submission's family is a non-empty name or None")


@dataclass(frozen=True)
class JobRecord:
    """How it was scored: everything two entries must share to be ranked together."""

    id: str
    task: str
    benchmark_version: str
    offsets: tuple[int, ...]
    pairs: dict[str, list[int]]  # offset -> wire pair indices
    seeds: tuple[int, ...]
    full: bool
    pairs_per_offset: int | None = None
    split: str = Split.DEV
    planner: dict = field(default_factory=dict)
    published: bool = False

    @property
    def total(self) -> int:
        return len(self.seeds) * sum(len(v) for v in self.pairs.values())

    def comparable(self) -> dict:
        """The fields that must be equal for two runs of one job id to be the same job."""
        return {"task": self.task, "split": self.split, "benchmark_version": self.benchmark_version,
                "offsets": list(self.offsets), "pairs": _pairs_json(self.pairs), "seeds": list(self.seeds),
                "planner": json.loads(json.dumps(self.planner))}


def _pairs_json(pairs: dict) -> dict[str, list[int]]:
    return {str(int(o)): [int(i) for i in v] for o, v in pairs.items()}


def _key(record: dict) -> tuple[int, int, int]:
    try:
        return int(record["offset"]), int(record["pair"]), int(record["seed"])
    except (KeyError, TypeError, ValueError):
        raise StoreError(f"an episode record needs integer offset, pair and seed; got {sorted(record)}") from None


class ResultStore:
    """The database at `path` (created with its schema when missing), opened in WAL mode.

    Every method is one transaction; a connection is used by one thread."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if str(path) != MEMORY:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        self.db.row_factory = sqlite3.Row
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")  # a committed chunk survives a power cut too
        self.db.execute("PRAGMA foreign_keys=ON")
        version = self.db.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, 1, SCHEMA_VERSION):
            self.db.close()
            raise StoreError(f"{self.path} has schema version {version}; this server reads {SCHEMA_VERSION}")
        self.db.executescript(f"BEGIN IMMEDIATE; {SCHEMA} COMMIT;")
        with self._transaction() as db:  # under the write lock: two processes opening a v1 file upgrade it once
            columns = {row["name"] for row in db.execute("PRAGMA table_info(submissions)")}
            if "family" not in columns:
                db.execute("ALTER TABLE submissions ADD COLUMN family TEXT")
            db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")

    @classmethod
    def in_state_dir(cls, state_dir: str | Path) -> ResultStore:
        return cls(Path(state_dir) / STORE_FILE)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *_) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self.db.execute("BEGIN IMMEDIATE")  # take the write lock now: no upgrade deadlock between writers
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    # --- writing -------------------------------------------------------------------------

    def open_job(self, job: JobRecord, submission: Submission, *, created: str) -> bool:
        """Record a job and its submission; True when new. Opening an existing job id again
        (a resumed batch) changes nothing, but must describe the same job."""
        with self._transaction() as db:
            return self._open_job(db, job, submission, created)

    def _open_job(self, db: sqlite3.Connection, job: JobRecord, submission: Submission, created: str) -> bool:
        row = db.execute("SELECT * FROM jobs WHERE id = ?", (job.id,)).fetchone()
        if row is not None:
            stored = {"task": row["task"], "split": row["split"], "benchmark_version": row["benchmark_version"],
                      "offsets": json.loads(row["offsets"]), "pairs": json.loads(row["pairs"]),
                      "seeds": json.loads(row["seeds"]), "planner": json.loads(row["planner"])}
            if stored != job.comparable():
                raise StoreError(f"job {job.id} is already in the store with other settings")
            if bool(row["full"]) != job.full:  # stored before complete contact slices counted as full
                db.execute("UPDATE jobs SET full = ? WHERE id = ?", (int(job.full), job.id))
            return False
        cursor = db.execute(
            "INSERT INTO submissions (kind, name, owner, content_hash, archive_sha256, modalities, latent_dim, "
            "parameters, created, family) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (submission.kind, submission.name, submission.owner, submission.content_hash,
             submission.archive_sha256, json.dumps(list(submission.modalities)), submission.latent_dim,
             submission.parameters, created, submission.family))
        db.execute(
            "INSERT INTO jobs (id, submission, task, split, benchmark_version, offsets, pairs_per_offset, pairs, "
            "full, planner, seeds, total, published, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (job.id, cursor.lastrowid, job.task, job.split, job.benchmark_version, json.dumps(list(job.offsets)),
             job.pairs_per_offset, json.dumps(_pairs_json(job.pairs)), int(job.full), json.dumps(job.planner),
             json.dumps(list(job.seeds)), job.total, int(job.published), created))
        return True

    def add_episodes(self, job_id: str, records: Iterable[dict]) -> int:
        """Insert a chunk of episode records in one transaction; returns how many were new
        (a record whose key is stored already is skipped, never duplicated or replaced)."""
        with self._transaction() as db:
            return self._add_episodes(db, job_id, list(records))

    def _add_episodes(self, db: sqlite3.Connection, job_id: str, records: list[dict]) -> int:
        allowed = self._allowed_keys(db, job_id)
        rows = []
        for record in records:
            key = _key(record)
            if key not in allowed:
                raise StoreError(f"episode (offset, pair, seed) = {key} is not part of job {job_id}")
            rows.append((job_id, *key, json.dumps(record, allow_nan=False)))
        before = db.total_changes
        db.executemany("INSERT OR IGNORE INTO episodes (job, goal_offset, pair, seed, record) "
                       "VALUES (?, ?, ?, ?, ?)", rows)
        return db.total_changes - before

    def _allowed_keys(self, db: sqlite3.Connection, job_id: str) -> set[tuple[int, int, int]]:
        row = db.execute("SELECT pairs, seeds FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise StoreError(f"no job {job_id!r} in the store")
        pairs, seeds = json.loads(row["pairs"]), json.loads(row["seeds"])
        return {(int(o), int(p), int(s)) for o, v in pairs.items() for p in v for s in seeds}

    def finish(self, job_id: str, summary: dict, *, finished: str) -> None:
        """Store the job's computed summary (its episodes stay rows). Every episode of the job
        must be stored first, so a summary never describes fewer episodes than it claims."""
        with self._transaction() as db:
            self._finish(db, job_id, summary, finished)

    def _finish(self, db: sqlite3.Connection, job_id: str, summary: dict, finished: str) -> None:
        missing = self._allowed_keys(db, job_id) - self._stored_keys(db, job_id)
        if missing:
            raise StoreError(f"job {job_id} lacks {len(missing)} episodes, e.g. {sorted(missing)[0]}")
        rest = {k: v for k, v in summary.items() if k != "episodes"}
        per_offset = {o: cell["success_rate"]["mean"] for o, cell in summary["per_offset"].items()}
        db.execute("INSERT OR REPLACE INTO summaries (job, success_rate, hard_success_rate, per_offset, summary, "
                   "finished) VALUES (?, ?, ?, ?, ?, ?)",
                   (job_id, summary["overall"]["success_rate"]["mean"],
                    summary["overall"]["hard_success_rate"]["mean"], json.dumps(per_offset),
                    json.dumps(rest, allow_nan=False), finished))

    def record_result(self, job: JobRecord, submission: Submission, summary: dict, *, created: str,
                      finished: str) -> None:
        """A finished job in one go (a server job's folder): job, episodes and summary, in one
        transaction, idempotent: recording it again changes nothing."""
        with self._transaction() as db:
            self._open_job(db, job, submission, created)
            self._add_episodes(db, job.id, list(summary["episodes"]))
            if db.execute("SELECT 1 FROM summaries WHERE job = ?", (job.id,)).fetchone() is None:
                self._finish(db, job.id, summary, finished)

    def set_published(self, job_id: str, published: bool) -> None:
        with self._transaction() as db:
            db.execute("UPDATE jobs SET published = ? WHERE id = ?", (int(published), job_id))

    def set_progress(self, job_id: str, progress: dict) -> None:
        """The running job's progress ({done, total, eta_s?}: what `job_status` shows)."""
        with self._transaction() as db:
            db.execute("INSERT OR REPLACE INTO progress (job, progress) VALUES (?, ?)",
                       (job_id, json.dumps(progress, allow_nan=False)))

    # --- reading -------------------------------------------------------------------------

    def _stored_keys(self, db: sqlite3.Connection, job_id: str) -> set[tuple[int, int, int]]:
        rows = db.execute("SELECT goal_offset, pair, seed FROM episodes WHERE job = ?", (job_id,))
        return {(int(r[0]), int(r[1]), int(r[2])) for r in rows}

    def episode_keys(self, job_id: str) -> set[tuple[int, int, int]]:
        """(offset, pair, seed) of every stored episode of the job."""
        return self._stored_keys(self.db, job_id)

    def episodes(self, job_id: str) -> list[dict]:
        """The job's episode records in the order they are played (EvaluationSpec.chunks): by
        planner seed, then offset in the job's order, then pair."""
        row = self.db.execute("SELECT offsets FROM jobs WHERE id = ?", (job_id,)).fetchone()
        order = {int(o): i for i, o in enumerate(json.loads(row["offsets"]))} if row is not None else {}
        rows = self.db.execute("SELECT goal_offset, pair, seed, record FROM episodes WHERE job = ?", (job_id,))
        played = sorted(rows, key=lambda r: (r["seed"], order.get(r["goal_offset"], r["goal_offset"]), r["pair"]))
        return [json.loads(r["record"]) for r in played]

    def has_job(self, job_id: str) -> bool:
        return self.db.execute("SELECT 1 FROM jobs WHERE id = ?", (job_id,)).fetchone() is not None

    def job_ids(self) -> list[str]:
        """Every job in the store, finished or not."""
        return [r["id"] for r in self.db.execute("SELECT id FROM jobs ORDER BY id")]

    def progress(self, job_id: str) -> dict | None:
        """The job's last progress (set_progress), None before its first."""
        row = self.db.execute("SELECT progress FROM progress WHERE job = ?", (job_id,)).fetchone()
        return None if row is None else json.loads(row["progress"])

    def has_summary(self, job_id: str) -> bool:
        return self.db.execute("SELECT 1 FROM summaries WHERE job = ?", (job_id,)).fetchone() is not None

    def summary(self, job_id: str) -> dict | None:
        """The stored summary with its episodes, or None before the job finished."""
        row = self.db.execute("SELECT summary FROM summaries WHERE job = ?", (job_id,)).fetchone()
        if row is None:
            return None
        return {**json.loads(row["summary"]), "episodes": self.episodes(job_id)}

    def entries(self) -> list[dict[str, Any]]:
        """Every finished job as a results row (the `results` op's), oldest first."""
        rows = self.db.execute(
            "SELECT j.*, s.kind, s.name, s.owner, s.content_hash, s.archive_sha256, s.modalities, s.latent_dim, "
            "s.parameters, s.family, r.success_rate, r.hard_success_rate, r.per_offset, r.summary, r.finished "
            "FROM jobs j JOIN submissions s ON s.id = j.submission JOIN summaries r ON r.job = j.id "
            "ORDER BY r.finished, j.id")
        return [_entry(row) for row in rows]


def _bounds(interval: dict | None) -> list[float] | None:
    return None if interval is None else [float(interval["low"]), float(interval["high"])]


def _entry(row: sqlite3.Row) -> dict[str, Any]:
    """A results row; the contact-pair rate and the episode-bootstrap interval come from the
    stored summary (nil for summaries made before they existed)."""
    pairs = json.loads(row["pairs"])
    summary = json.loads(row["summary"])
    overall = summary["overall"]
    return {
        "job": row["id"], "name": row["name"], "kind": row["kind"], "owner": row["owner"],
        "published": bool(row["published"]), "task": row["task"], "split": row["split"],
        "benchmark_version": row["benchmark_version"], "offsets": json.loads(row["offsets"]),
        "pairs_per_offset": row["pairs_per_offset"], "pairs": {o: len(v) for o, v in pairs.items()},
        "slice": slice_id(pairs), "full": bool(row["full"]), "seeds": json.loads(row["seeds"]),
        "planner": json.loads(row["planner"]), "modalities": json.loads(row["modalities"]),
        "family": row["family"], "pair_slice": summary["benchmark"].get("pair_slice", PAPER_SLICE),
        "latent_dim": row["latent_dim"], "parameters": row["parameters"],
        "checkpoint_sha256": row["archive_sha256"], "content_hash": row["content_hash"],
        "success_rate": row["success_rate"], "hard_success_rate": row["hard_success_rate"],
        "contact_success_rate": (overall.get("contact_success_rate") or {}).get("mean"),
        "success_interval": _bounds(overall.get("success_interval")),
        "per_offset": json.loads(row["per_offset"]), "episodes": row["total"], "finished": row["finished"],
    }
