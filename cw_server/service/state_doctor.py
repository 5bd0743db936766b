"""Damaged state found, moved aside and rebuilt where it can be: at every server start and by
`cw-server doctor --state-dir D`.

A torn job.json used to make its job vanish (NOT_FOUND) while `results` still listed it, and
an unreadable results.sqlite stopped the server for good. Now nothing damaged is read,
deleted or silently skipped: it is moved under STATE/quarantine/STAMP/ (same relative path),
each finding is logged and listed in that folder's REPORT.json, and what has another copy is
rebuilt from it: a finished job's record from the results store; the store from the finished
jobs' folders (JobQueue re-records every done job the store lacks when it opens). A job whose
only record was its job.json keeps all its files in quarantine, for a person to judge.
"""
from __future__ import annotations

import logging
import os
import secrets
import sqlite3
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from cw_client.shared.jsonfile import write_json
from cw_server.eval.job_folder import JOB_FILE, JobFolder
from cw_server.eval.store import STORE_FILE, ResultStore
from cw_server.service.jobs import DONE, JOB_FIELDS, Job

log = logging.getLogger("cw_server.service.state_doctor")

QUARANTINE = "quarantine"
REPORT = "REPORT.json"


@dataclass(frozen=True)
class Finding:
    """One damaged thing: where it was, what was wrong, what was done about it."""

    path: str
    problem: str
    action: str
    recovered: bool


class Quarantine:
    """STATE/quarantine/STAMP/, made when the first thing is moved there."""

    def __init__(self, state_dir: Path) -> None:
        self.state_dir = state_dir
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.folder = state_dir / QUARANTINE / f"{stamp}-{secrets.token_hex(3)}"

    def move(self, path: Path) -> Path:
        """Move `path` (a file or folder of the state dir) aside, keeping its relative path."""
        target = self.folder / path.relative_to(self.state_dir)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(path, target)
        return target


def examine(state_dir: Path) -> list[Finding]:
    """Quarantine what is damaged in `state_dir` and rebuild what has another copy; the findings
    are logged and written to the quarantine's REPORT.json (nothing is found: nothing written)."""
    quarantine = Quarantine(state_dir)
    findings = _check_store(state_dir, quarantine)
    if (state_dir / "jobs").is_dir():
        with ResultStore.in_state_dir(state_dir) as store:
            for folder in sorted((state_dir / "jobs").iterdir()):
                finding = _check_job(folder, store, quarantine) if (folder / JOB_FILE).exists() else None
                if finding is not None:
                    findings.append(finding)
    for finding in findings:
        log.warning("damaged state: %s: %s; %s", finding.path, finding.problem, finding.action)
    if findings:
        write_json(quarantine.folder / REPORT, [asdict(finding) for finding in findings])
    return findings


def _check_store(state_dir: Path, quarantine: Quarantine) -> list[Finding]:
    path = state_dir / STORE_FILE
    if not path.exists():
        return []
    try:
        with sqlite3.connect(path) as db:
            verdict = db.execute("PRAGMA quick_check").fetchone()[0]
    except sqlite3.DatabaseError as error:
        verdict = str(error)
    if verdict == "ok":
        return []
    moved = [quarantine.move(part) for part in (path, Path(f"{path}-wal"), Path(f"{path}-shm")) if part.exists()]
    return [Finding(str(path), f"the results store is damaged ({verdict})",
                    f"moved to {moved[0]}; a new store is rebuilt from the finished jobs' folders; batch entries "
                    f"and baselines only it held may be salvaged with `sqlite3 {moved[0]} .recover`", False)]


def _check_job(folder: Path, store: ResultStore, quarantine: Quarantine) -> Finding | None:
    """A job.json that is not a whole job record is moved aside, then rebuilt from the store
    when the job finished; otherwise the whole folder goes to quarantine."""
    job_folder = JobFolder(folder)
    try:
        data = job_folder.read_job()
        Job(**{k: v for k, v in data.items() if k in JOB_FIELDS})
        return None
    except (ValueError, TypeError, AttributeError) as error:
        problem = f"{JOB_FILE} is not a job record ({type(error).__name__}: {error})"
    entry = next((row for row in store.entries() if row["job"] == folder.name), None)
    if entry is None:
        kept = quarantine.move(folder)
        return Finding(str(folder), problem, f"not recoverable (the store holds no finished job {folder.name}): "
                       f"the folder is kept at {kept}", False)
    moved = quarantine.move(job_folder.job_file)
    job_folder.write_job(asdict(job_from_entry(entry)))
    return Finding(str(folder), problem, f"rebuilt from the results store (the damaged file is at {moved})", True)


def job_from_entry(entry: dict) -> Job:
    """A finished job's record as the results store describes it (`results` row)."""
    spec = {"task": entry["task"], "offsets": entry["offsets"], "seeds": entry["seeds"],
            "pairs_per_offset": entry["pairs_per_offset"]}
    return Job(id=entry["job"], name=entry["name"], task=entry["task"], spec=spec,
               checkpoint_sha256=entry["checkpoint_sha256"], total=entry["episodes"], state=DONE,
               submitted=entry["finished"], finished=entry["finished"], owner=entry["owner"],
               published=entry["published"], kind=entry["kind"], split=entry["split"],
               benchmark_version=entry["benchmark_version"], modalities=entry["modalities"],
               message="record rebuilt from the results store after its job.json was damaged")


def report(findings: list[Finding]) -> str:
    """The findings as lines for a person."""
    return "\n".join(f"{f.path}: {f.problem}\n  -> {f.action}" for f in findings) or "no damaged state found"

