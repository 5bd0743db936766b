"""The folder of one scored run: every file name, and the one reader and writer of each.

A checkpoint job (written by the queue, cw_server.service.jobs, and its evaluation
process, `job_worker` and `evaluation`), a server-recorded action-stream run (its session,
`stream`) and `cw-server evaluate --out` share this layout:

- job.json: the queue's record of the job, rewritten atomically on every transition;
- checkpoint.tar: the submitted archive (checkpoint jobs);
- metrics_summary.json: the summary, written from the results store once the job's summary
  is stored there (its episodes included), for people and for rebuilding a damaged store;
- log.txt: the evaluation process's output; .lock: held by the process writing the job;
- results.sqlite (`cw-server evaluate` only): the run's own results store, where its
  episodes are written as units finish and a re-run resumes from (a server's jobs write
  the server's store, state_dir/results.sqlite).

The episodes and the progress of a run live in the results store (cw_server.eval.store),
not here. JSON files are written whole (`cw_client.shared.atomic`).
"""
from __future__ import annotations

import fcntl
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from cw_client.shared.jsonfile import write_json

JOB_FILE = "job.json"
CHECKPOINT_FILE = "checkpoint.tar"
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
