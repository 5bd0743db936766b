"""Where a result came from: code version, git commit and the versions of what it ran on.

Datasets, checkpoints and evaluation summaries all record this, so it is written once.
Every lookup degrades to None instead of failing (no git, package not installed).
The code version is `cw_client.__version__`, the one place it is written (setup.cfg reads
it too). The commit comes from git in a checkout; an installed package (a wheel, a Docker
image) has no `.git`, so it reads `CW_GIT_COMMIT` (the image sets it from a build argument).
"""
from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from datetime import UTC, datetime
from pathlib import Path

from cw_client import __version__

REPO_ROOT = Path(__file__).resolve().parents[1]
GIT_COMMIT_ENV = "CW_GIT_COMMIT"


def now() -> str:
    """UTC time in ISO 8601, to the second."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def package_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def git(*args: str) -> str | None:
    """Output of a git command in the source tree, or None outside a checkout (an installed
    package must not report the commit of whatever repository its site-packages sits in)."""
    if not (REPO_ROOT / ".git").exists():
        return None
    try:
        result = subprocess.run(["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout.strip() if result.returncode == 0 else None


def code_version() -> str:
    return __version__


def git_commit() -> str | None:
    return git("rev-parse", "HEAD") or os.environ.get(GIT_COMMIT_ENV) or None


def software_versions(*packages: str) -> dict:
    """Python, this package, its git commit (and whether the tree was dirty) and `packages`."""
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return {
        "python": platform.python_version(),
        "contactworld_pybullet": code_version(),
        "git_commit": git_commit(),
        "git_dirty": None if dirty is None else bool(dirty),
        **{name: package_version(name) for name in packages},
    }
