"""Leaderboard entries from a server state dir's job folders, as the server writes them.

A finished checkpoint job is the folder STATE/jobs/<id>/ holding job.json (state "done"),
metrics_summary.json and checkpoint.tar (cw_server/service/jobs.py). The summary does not
name the modalities; the checkpoint's config.json does, so it is read from the archive
(only that member, bounded in size, parsed as the strict model config: nothing is
unpickled or built). Folders that are not finished jobs are left out; finished ones whose
files cannot be read are reported as skipped with the reason, and the rest still load.

The names below are the service's on-disk layout (this stage cannot import the service).
"""
from __future__ import annotations

import json
import tarfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from cw_server.leaderboard.entries import Entry
from cw_server.model.config import ConfigError, ModelConfig

JOBS_DIR = "jobs"
JOB_FILE = "job.json"
SUMMARY_FILE = "metrics_summary.json"
CHECKPOINT_FILE = "checkpoint.tar"
CONFIG_MEMBER = "config.json"
DONE = "done"
MAX_CONFIG_BYTES = 1 << 20


class JobFolderError(ValueError):
    """A finished job's folder whose files cannot be read as a leaderboard entry."""


@dataclass
class Loaded:
    entries: list[Entry] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # "job id: reason" for unreadable finished jobs


def _member(archive: Path, name: str) -> bytes:
    """One member of an uncompressed tar or zip checkpoint archive, at most MAX_CONFIG_BYTES
    (read from the archive in place: the weights are never loaded)."""
    try:
        if zipfile.is_zipfile(archive):
            with zipfile.ZipFile(archive) as zf:
                info = zf.getinfo(name)
                if info.file_size > MAX_CONFIG_BYTES:
                    raise JobFolderError(f"{archive}: {name} is larger than {MAX_CONFIG_BYTES} bytes")
                return zf.read(info)
        with tarfile.open(archive, mode="r:") as tf:
            member = tf.getmember(name)
            extracted = tf.extractfile(member) if member.isreg() and member.size <= MAX_CONFIG_BYTES else None
            if extracted is None:
                raise JobFolderError(f"{archive}: {name} is not a regular file of at most {MAX_CONFIG_BYTES} bytes")
            return extracted.read()
    except (KeyError, tarfile.TarError, zipfile.BadZipFile, OSError) as error:
        raise JobFolderError(f"{archive}: cannot read {name}: {error}") from None


def checkpoint_modalities(archive: Path) -> tuple[str, ...]:
    """The observation keys the checkpoint's model consumes, from its config.json."""
    data = _member(archive, CONFIG_MEMBER)
    try:
        return ModelConfig.from_dict(json.loads(data)["model"]).modalities
    except (ValueError, KeyError, TypeError, ConfigError) as error:
        raise JobFolderError(f"{archive}: {CONFIG_MEMBER} names no model config: {error}") from None


def entry_of_job(folder: Path) -> Entry | None:
    """The entry of a finished job's folder; None when the folder holds no finished job."""
    try:
        job = json.loads((folder / JOB_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(job, dict) or job.get("state") != DONE:
        return None
    try:
        summary = json.loads((folder / SUMMARY_FILE).read_text())
    except (OSError, ValueError) as error:
        raise JobFolderError(f"{folder}: no readable {SUMMARY_FILE}: {error}") from None
    modalities = summary["submission"].get("modalities")
    if modalities is None:
        modalities = checkpoint_modalities(folder / CHECKPOINT_FILE)
    try:
        return Entry.from_summary(summary, entry_id=str(job["id"]), modalities=modalities, finished=job.get("finished"),
                                  provenance={"job": job["id"], "owner": job.get("owner"),
                                              "published": job.get("published", False),
                                              "submitted": job.get("submitted")})
    except (KeyError, TypeError, ValueError) as error:
        raise JobFolderError(f"{folder}: {SUMMARY_FILE} is not a metrics summary: {error!r}") from None


def load_state_dir(state_dir: Path, *, published_only: bool = False) -> Loaded:
    """Entries of every finished job under STATE/jobs (only published ones if asked)."""
    loaded = Loaded()
    for folder in sorted((Path(state_dir) / JOBS_DIR).glob("*/")):
        try:
            entry = entry_of_job(folder)
        except JobFolderError as error:
            loaded.skipped.append(f"{folder.name}: {error}")
            continue
        if entry is not None and (entry.provenance.get("published") or not published_only):
            loaded.entries.append(entry)
    return loaded


def job_entry(state_dir: Path, job_id: str) -> Entry:
    """A finished job's entry, by id (for `cw-server video`)."""
    folder = Path(state_dir) / JOBS_DIR / job_id
    if "/" in job_id or job_id in ("", ".", "..") or not (folder / JOB_FILE).exists():
        raise JobFolderError(f"no job {job_id!r} in {Path(state_dir) / JOBS_DIR}")
    entry = entry_of_job(folder)
    if entry is None:
        raise JobFolderError(f"job {job_id} has not finished")
    return entry
