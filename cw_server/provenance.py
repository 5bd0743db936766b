"""Where a result came from: code version, git commit and the versions of what it ran on.

Datasets, checkpoints and (later) evaluation summaries all record this, so it is written
once. Every lookup degrades to None instead of failing (no git, package not installed).
"""
from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from datetime import datetime, timezone
from pathlib import Path

from cw_client import __version__

REPO_ROOT = Path(__file__).resolve().parents[1]
DISTRIBUTION = "contactworld-pybullet"


def now() -> str:
    """UTC time in ISO 8601, to the second."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def package_version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def git(*args: str) -> str | None:
    """Output of a git command in the source tree, or None outside a checkout."""
    try:
        result = subprocess.run(["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout.strip() if result.returncode == 0 else None


def code_version() -> str:
    return package_version(DISTRIBUTION) or __version__


def software_versions(*packages: str) -> dict:
    """Python, this package, its git commit (and whether the tree was dirty) and `packages`."""
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return {
        "python": platform.python_version(),
        "contactworld_pybullet": code_version(),
        "git_commit": git("rev-parse", "HEAD"),
        "git_dirty": None if dirty is None else bool(dirty),
        **{name: package_version(name) for name in packages},
    }
