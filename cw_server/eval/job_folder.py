"""The folder of one scored run: every file name, and the one reader and writer of each.

A checkpoint job (written by its evaluation process, `cw_server.service.job_worker` and
`evaluation`), a server-recorded action-stream run (written by its session, `stream`) and
`cw-server evaluate --out` share this layout, so the queue (`cw_server.service.jobs`) reads
every kind of run alike:

- job.json: the queue's record of the job, rewritten atomically on every transition;
- checkpoint.tar: the submitted archive (checkpoint jobs);
- spec.json: the spec and checkpoint an evaluation's episodes belong to;
- episodes.jsonl: one row per finished episode, appended and fsynced;
- progress.json: {done, total, eta_s} (eta_s left out for a stream run, whose pace its
  client sets), rewritten atomically after every episode;
- metrics_summary.json: the summary, written last: a run with one is finished;
- log.txt: the evaluation process's output; .lock: held by the process writing the job.

JSON files are written whole (`cw_client.shared.atomic`); a progress file that is missing or
unreadable reads as nothing done, since progress is advisory and a status reply must not fail.
"""
from __future__ import annotations

import fcntl
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from cw_client.shared.jsonfile import write_json
from cw_server.eval.progress import Progress
from cw_server.eval.summary import append_rows, cut_torn_tail, read_episodes

JOB_FILE = "job.json"
CHECKPOINT_FILE = "checkpoint.tar"
SPEC_FILE = "spec.json"
EPISODES_FILE = "episodes.jsonl"
PROGRESS_FILE = "progress.json"
SUMMARY_FILE = "metrics_summary.json"
LOG_FILE = "log.txt"
LOCK_FILE = ".lock"
# CSI sequences (colours: ESC [ 1 ; 32 m), OSC sequences (titles, links: ESC ] ... BEL or
# ESC \\), any other escape, and C0 control characters but tab and line breaks.
TERMINAL_CODES = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)|\x1b.?"
                            r"|[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")


@dataclass(frozen=True)
class JobFolder:
    """One run's folder (see the module docstring); `path` need not exist yet."""

    path: Path

    @property
    def job_file(self) -> Path:
        return self.path / JOB_FILE

    @property
    def checkpoint(self) -> Path:
        return self.path / CHECKPOINT_FILE

    @property
    def spec_file(self) -> Path:
        return self.path / SPEC_FILE

    @property
    def episodes_file(self) -> Path:
        return self.path / EPISODES_FILE

    @property
    def progress_file(self) -> Path:
        return self.path / PROGRESS_FILE

    @property
    def summary_file(self) -> Path:
        return self.path / SUMMARY_FILE

    @property
    def log_file(self) -> Path:
        return self.path / LOG_FILE

    def read_job(self) -> dict:
        """job.json as written (ValueError when torn or not JSON: no record was promised)."""
        return json.loads(self.job_file.read_text())

    def write_job(self, record: dict) -> None:
        write_json(self.job_file, record)

    def read_spec(self) -> dict | None:
        """spec.json, None before an evaluation wrote one."""
        return json.loads(self.spec_file.read_text()) if self.spec_file.exists() else None

    def write_spec(self, identity: dict) -> None:
        write_json(self.spec_file, identity)

    def resume_episodes(self) -> list[dict]:
        """The stored episode rows, ready for more to be appended: a line a kill left torn is
        cut off first, so the next append starts a line of its own."""
        cut_torn_tail(self.episodes_file)
        return read_episodes(self.episodes_file)

    def append_episodes(self, rows: list[dict]) -> None:
        append_rows(self.episodes_file, rows)

    def read_progress(self, total: int | None) -> dict:
        """progress.json; {done: 0, total} when it is missing, torn or not an object."""
        try:
            progress = json.loads(self.progress_file.read_text())
        except (OSError, ValueError):
            progress = None
        return progress if isinstance(progress, dict) else {"done": 0, "total": total}

    def write_progress(self, progress: Progress, *, timed: bool = True) -> None:
        """PROGRESS as {done, total, eta_s}; without eta_s when not TIMED (a stream run)."""
        data = progress.to_dict()
        if not timed:
            del data["eta_s"]
        write_json(self.progress_file, data)

    def has_summary(self) -> bool:
        return self.summary_file.exists()

    def read_summary(self) -> dict:
        return json.loads(self.summary_file.read_text())

    def write_summary(self, summary: dict) -> None:
        write_json(self.summary_file, summary)

    def log_tail(self, lines: int) -> list[str]:
        """The last LINES non-blank lines of log.txt (none before the process started), as
        plain text: terminal escape sequences (Ray colours its log lines) and other control
        characters are cut, so a status reply shows words, not codes, on any terminal."""
        if not self.log_file.exists():
            return []
        text = TERMINAL_CODES.sub("", self.log_file.read_text(errors="replace")).splitlines()
        return [line for line in text if line.strip()][-lines:]

    def lock(self) -> IO[str]:
        """Block until no other process holds this folder's lock, then hold it for as long as
        the returned file stays open (a process's lifetime): two processes never write one job."""
        handle = open(self.path / LOCK_FILE, "w")
        fcntl.flock(handle, fcntl.LOCK_EX)
        return handle
