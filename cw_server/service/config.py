"""The server's configuration: command-line options plus one TOML file (`--config`).

The file holds what an operator sets once for a lab: job size limits, per-user quotas,
who is an admin. Unknown keys are errors, so a misspelt quota never silently means "no
limit". Example (docs/protocol.md, "Security"):

    admins = ["alice"]
    [limits]
    max_seeds = 8
    [quotas]                 # every user
    sessions = 4
    upload_bytes_per_day = 1_000_000_000
    [user_quotas.alice]      # one user's own (missing keys: the [quotas] value)
    sessions = 8
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from cw_server.service.limits import JobLimits
from cw_server.service.quotas import Quota

TOP_LEVEL = {"admins", "limits", "quotas", "user_quotas"}


@dataclass(frozen=True)
class ServerConfig:
    bind: str = "tcp://127.0.0.1:5555"
    state_dir: Path = Path("cw_state")
    max_sessions: int = 16
    idle_timeout_s: float = 600.0
    spare_workers: int = 1  # session workers started ahead, so `open` skips the imports
    job_parallel: int = 1
    job_threads: int = 2
    job_retries: int = 2  # automatic restarts of a job whose process died
    backend: str = "local"  # where job chunks are played (cw_server.eval.backends)
    ray_address: str | None = None  # the Ray cluster of backend "ray" (None: RAY_ADDRESS or a local one)
    max_upload_bytes: int = 256 * 1024 * 1024
    upload_chunk_bytes: int = 1024 * 1024
    reply_cache_bytes: int = 256 * 1024 * 1024
    poll_ms: int = 200
    auth_dir: Path | None = None  # CURVE keys (auth.py); None: no authentication
    insecure: bool = False  # allow a non-loopback bind without authentication
    benchmark_dir: Path | None = None  # pairs that runs and jobs are scored on; None: the shipped dev split
    limits: JobLimits = JobLimits()
    quota: Quota = Quota()
    user_quotas: dict[str, Quota] = field(default_factory=dict)
    admins: frozenset[str] = frozenset()

    def session_limit(self, user: str | None) -> int:
        """Sessions one user may hold: their quota, else (with authentication) half the
        slots, so that no single user can lock the others out."""
        quota = self.user_quotas.get(user, self.quota).sessions if user is not None else self.quota.sessions
        if quota is not None:
            return min(quota, self.max_sessions)
        return max(1, self.max_sessions // 2) if self.auth_dir is not None else self.max_sessions


def read_config_file(path: Path) -> dict:
    """ServerConfig fields from a TOML file; ValueError naming the problem."""
    with open(path, "rb") as f:
        table = tomllib.load(f)
    unknown = set(table) - TOP_LEVEL
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(TOP_LEVEL)}")
    known_limits = {f.name for f in fields(JobLimits)}
    limits = table.get("limits", {})
    if set(limits) - known_limits or not all(isinstance(v, int) and v > 0 for v in limits.values()):
        raise ValueError(f"{path}: [limits] takes positive ints for {sorted(known_limits)}; got {limits}")
    admins = table.get("admins", [])
    if not isinstance(admins, list) or not all(isinstance(a, str) for a in admins):
        raise ValueError(f"{path}: admins must be a list of user names")
    quota = Quota.from_table(table.get("quotas", {}))
    users = {name: Quota.from_table(t, quota, f"user_quotas.{name}")
             for name, t in table.get("user_quotas", {}).items()}
    return {"limits": JobLimits(**limits), "quota": quota, "user_quotas": users, "admins": frozenset(admins)}
