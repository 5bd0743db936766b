"""The server's settings, declared once: each field of `ServerConfig` names its value rule and
its help, and that one declaration gives `cw-server serve`'s flags, the keys of its TOML file
(`--config FILE`), the validation and the README's table of settings (`settings_markdown`).

A setting's TOML key is its field name and its flag is the same name with dashes
(`max_sessions`, `--max-sessions`); older flag spellings stay as aliases (`--auth` for
`--auth-dir`). Structured settings (job limits, quotas, admins) are file-only. A flag wins
over the file, the file over the default. Every value is checked when a `ServerConfig` is
made, however it was made, and a bad one is a `SettingError` that names the setting (unknown
keys too, so a misspelt quota never silently means "no limit"). Example (docs/protocol.md,
"Security"):

    bind = "tcp://0.0.0.0:5555"
    auth_dir = "keys"
    admins = ["alice"]
    [limits]
    max_seeds = 8
    [quotas]                 # every user
    sessions = 4
    upload_bytes_per_day = 1_000_000_000
    [user_quotas.alice]      # one user's own (missing keys: the [quotas] value)
    sessions = 8

Run `python -m cw_server.service.config` to print the README's table of settings.
"""
from __future__ import annotations

import importlib.util
import os
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

from cw_client.shared.protocol import DEFAULT_ADDRESS, MAX_MESSAGE_BYTES
from cw_server.eval.backends import BACKENDS
from cw_server.service.auth import is_loopback
from cw_server.service.limits import JobLimits, brief, is_int
from cw_server.service.quotas import Quota

ENVELOPE_BYTES = 4096  # room an upload chunk's request needs besides its data, within MAX_MESSAGE_BYTES
TRANSPORTS = ("tcp", "ipc", "inproc")  # ZeroMQ transports a ROUTER socket can bind


class SettingError(ValueError):
    """A setting's value is refused: `setting` is its name (the field and TOML key); the text
    spells it as its flag, or as `FILE: key` when the value came from a config file."""

    def __init__(self, setting: str, problem: str, origin: Path | None = None) -> None:
        self.setting, self.problem, self.origin = setting, problem, origin
        spelled = f"{origin}: {setting}" if origin is not None else SETTINGS_BY_NAME[setting].spelled
        super().__init__(f"{spelled} {problem}")


@dataclass(frozen=True)
class Rule:
    """How a setting's values are read and checked: `check` takes the value from Python or a
    TOML file (and the config checked so far, for settings that build on another) and returns
    the stored value or raises ValueError with what is wrong; `parse` reads a flag's text
    (None: the setting has no flag)."""

    describe: str  # "an int >= 1": the docs' "value" column and the error text
    check: Callable[[Any, Any], Any]
    parse: Callable[[str], Any] | None = str
    switch: bool = False  # a flag without a value that sets True
    metavar: str | None = None  # how --help names a flag's value (a setting may name it better)


def _refuse(rule: str, value: object) -> ValueError:
    return ValueError(f"must be {rule}; got {brief(value)}")


def integer(minimum: int, maximum: int | None = None) -> Rule:
    """An int in [minimum, maximum] (bools are not ints here)."""
    describe = f"an int >= {minimum}" if maximum is None else f"an int in [{minimum}, {maximum}]"

    def check(value: Any, _: Any) -> int:
        if not is_int(value) or value < minimum or (maximum is not None and value > maximum):
            raise _refuse(describe, value)
        return value

    return Rule(describe, check, int, metavar="N")


def seconds() -> Rule:
    """A positive number of seconds, stored as a float."""
    def check(value: Any, _: Any) -> float:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
            raise _refuse("a number > 0", value)
        return float(value)

    return Rule("a number > 0 (seconds)", check, float, metavar="SECONDS")


def choice(options: tuple[str, ...]) -> Rule:
    describe = "one of " + ", ".join(options)

    def check(value: Any, _: Any) -> str:
        if value not in options:
            raise _refuse(describe, value)
        return value

    return Rule(describe, check, metavar="{" + ",".join(options) + "}")


def address() -> Rule:
    """A ZeroMQ endpoint such as tcp://127.0.0.1:5555."""
    describe = "a ZeroMQ address TRANSPORT://ENDPOINT (" + ", ".join(TRANSPORTS) + ")"

    def check(value: Any, _: Any) -> str:
        transport, _sep, endpoint = value.partition("://") if isinstance(value, str) else ("", "", "")
        if transport not in TRANSPORTS or not endpoint:
            raise _refuse(describe, value)
        return value

    return Rule(describe, check, metavar="ADDR")


def folder(optional: bool) -> Rule:
    """A path (a str from a flag or TOML), stored as a Path; None allowed when optional."""
    def check(value: Any, _: Any) -> Path | None:
        if value is None and optional:
            return None
        if not isinstance(value, (str, os.PathLike)) or not str(value):
            raise _refuse("a path", value)
        return Path(value)

    return Rule("a path" + (" or none" if optional else ""), check, Path, metavar="DIR")


def optional_text() -> Rule:
    def check(value: Any, _: Any) -> str | None:
        if value is not None and (not isinstance(value, str) or not value):
            raise _refuse("a non-empty string", value)
        return value

    return Rule("a string or none", check)


def switch() -> Rule:
    def check(value: Any, _: Any) -> bool:
        if not isinstance(value, bool):
            raise _refuse("true or false", value)
        return value

    return Rule("true or false", check, None, switch=True)


def job_limits() -> Rule:
    known = [f.name for f in fields(JobLimits)]
    describe = f"a table of positive ints: {', '.join(known)}"

    def check(value: Any, _: Any) -> JobLimits:
        if isinstance(value, JobLimits):
            return value
        if (not isinstance(value, dict) or set(value) - set(known)
                or not all(is_int(v) and v > 0 for v in value.values())):
            raise ValueError(f"must be {describe}; got {value if isinstance(value, dict) else brief(value)}")
        return JobLimits(**value)

    return Rule(describe, check, None)


def quota() -> Rule:
    """Every user's quota ([quotas]); keys it leaves out mean no limit of its own."""
    def check(value: Any, _: Any) -> Quota:
        if isinstance(value, Quota):
            return value
        if not isinstance(value, dict):
            raise _refuse("a table", value)
        return Quota.from_table(value)

    return Rule("a table of non-negative ints: " + ", ".join(f.name for f in fields(Quota)), check, None)


def user_quotas() -> Rule:
    """One table per user; keys a user's table leaves out come from [quotas]."""
    def check(value: Any, config: Any) -> dict[str, Quota]:
        if not isinstance(value, dict) or not all(isinstance(name, str) for name in value):
            raise _refuse("a table of users' quota tables", value)
        return {name: q if isinstance(q, Quota) else Quota.from_table(q, config.quotas, f"user_quotas.{name}")
                for name, q in value.items()}

    return Rule("a table per user, as [quotas]", check, None)


def user_names() -> Rule:
    def check(value: Any, _: Any) -> frozenset[str]:
        if not isinstance(value, (list, tuple, set, frozenset)) or not all(isinstance(a, str) for a in value):
            raise _refuse("a list of user names", value)
        return frozenset(value)

    return Rule("a list of user names", check, None)


def setting(default: Any, rule: Rule, help: str, *, aliases: tuple[str, ...] = (), metavar: str | None = None,
            factory: Callable[[], Any] | None = None) -> Any:
    """One row of the table: a ServerConfig field whose metadata holds its rule and help
    (`factory` instead of a default for a mutable value)."""
    metadata = {"rule": rule, "help": help, "aliases": aliases, "metavar": metavar}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class ServerConfig:
    """Everything `Server` is told, checked on creation (SettingError otherwise)."""

    bind: str = setting(DEFAULT_ADDRESS, address(), "where the ROUTER socket listens; a non-loopback address "
                        "needs auth_dir (or insecure)")
    state_dir: Path = setting(Path("cw_state"), folder(False), "jobs, results, uploads and audit.jsonl; they "
                              "survive restarts")
    auth_dir: Path | None = setting(None, folder(True), "CURVE authentication: DIR/server.key_secret and one "
                                    "DIR/users/NAME.key per user; none: no authentication",
                                    aliases=("--auth",))
    insecure: bool = setting(False, switch(), "allow a non-loopback bind without auth_dir (trusted networks only)")
    benchmark_dir: Path | None = setting(None, folder(True), "score runs and jobs on the pairs in DIR (a private "
                                         "test split from `cw-server pairs build --split test`); none: the shipped "
                                         "public dev split", aliases=("--benchmark",))
    max_sessions: int = setting(16, integer(1), "sessions open at once, all users together")
    idle_timeout_s: float = setting(600.0, seconds(), "seconds without traffic after which a session or upload "
                                    "is dropped", aliases=("--idle-timeout",))
    spare_workers: int = setting(1, integer(0), "session processes started ahead, so that `open` skips the imports")
    job_parallel: int = setting(1, integer(1), "evaluation jobs run at once")
    job_threads: int = setting(2, integer(1), "torch threads per evaluation")
    job_retries: int = setting(2, integer(0), "automatic restarts of a job whose evaluation process died "
                               "(a model that fails, e.g. returns NaN, fails its job at once)")
    validators: int = setting(2, integer(1), "checkpoint validation processes, each used for one validation; "
                              "one user has at most one validation running while others wait")
    validate_timeout_s: float = setting(60.0, seconds(), "wall-clock limit of one checkpoint's validation; "
                                        "past it the validation process is killed and the submit refused")
    backend: str = setting("local", choice(BACKENDS), "where job chunks are played: in each job's process (local) "
                           "or on a Ray cluster (ray, pip install '.[cluster]'); sessions stay on this machine")
    ray_address: str | None = setting(None, optional_text(), "the Ray cluster's head (host:6379 or 'auto') for "
                                      "backend ray; none: RAY_ADDRESS, else one local Ray instance that the server "
                                      "starts and stops with itself", metavar="ADDRESS")
    max_upload_bytes: int = setting(256 * 1024 * 1024, integer(1), "the largest checkpoint upload")
    max_uploads: int = setting(16, integer(1), "uploads in progress at once, all users together")
    max_user_uploads: int = setting(4, integer(1), "uploads one user may have in progress at once, under "
                                    "authentication (without it every client is one user: max_uploads applies)")
    upload_chunk_bytes: int = setting(1024 * 1024, integer(1, MAX_MESSAGE_BYTES - ENVELOPE_BYTES),
                                      "bytes per upload_chunk (told to clients in hello)")
    reply_cache_bytes: int = setting(256 * 1024 * 1024, integer(64 * 1024), "bytes of replies kept for retries "
                                     "(counted with their bookkeeping), all clients together; when clients active "
                                     "within idle_timeout_s fill it, a new client's requests that change state are "
                                     "refused (retryable)")
    reply_cache_client_bytes: int = setting(32 * 1024 * 1024, integer(64 * 1024), "one client's quota of "
                                            "reply_cache_bytes: only its own traffic evicts its replies (a retry "
                                            "of an evicted one is REPLY_EVICTED); a reply larger is not kept")
    max_unread_reply_bytes: int = setting(32 * 1024 * 1024, integer(1), "bytes of replies one connection may "
                                          "leave unread: beyond, its large replies are withheld (kept for a retry) "
                                          "and its requests refused (retryable)")
    poll_ms: int = setting(200, integer(1), "the socket loop's longest wait, and how often it expires sessions "
                           "and uploads and tends job processes")
    log_file: Path | None = setting(None, folder(True), "the server's log, rotated at log_max_bytes; none: "
                                    "standard error (rotated by whoever reads it)", metavar="FILE")
    log_max_bytes: int = setting(64 * 1024 * 1024, integer(4096), "the size at which log_file is rotated "
                                 "(FILE.1 is the newest old one)")
    audit_max_bytes: int = setting(64 * 1024 * 1024, integer(4096), "the size at which state_dir/audit.jsonl is "
                                   "rotated (audit.jsonl.1 is the newest old one)")
    log_backups: int = setting(4, integer(1), "rotated files kept of log_file and of audit.jsonl each; the oldest "
                               "is deleted")
    limits: JobLimits = setting(JobLimits(), job_limits(), "caps on one job, reported by hello")
    quotas: Quota = setting(Quota(), quota(), "every user's quotas; a key left out is no limit of its own")
    user_quotas: dict[str, Quota] = setting(MISSING, user_quotas(), "one user's own quotas ([user_quotas.NAME]); keys "
                                            "left out come from quotas", factory=dict)
    admins: frozenset[str] = setting(frozenset(), user_names(), "users who see and may act on everything")

    def __post_init__(self) -> None:
        for entry in SETTINGS:  # in table order: user_quotas builds on quotas
            try:
                object.__setattr__(self, entry.name, entry.rule.check(getattr(self, entry.name), self))
            except ValueError as error:
                raise SettingError(entry.name, str(error)) from None
        if self.ray_address is not None and self.backend != "ray":
            raise SettingError("ray_address", f"needs --backend ray; got backend {self.backend!r}")
        if self.backend == "ray" and importlib.util.find_spec("ray") is None:
            raise SettingError("backend", "ray needs Ray: pip install '.[cluster]'")
        if self.auth_dir is None and not self.insecure and not is_loopback(self.bind):
            raise SettingError("bind", f"{self.bind}: refusing to bind without authentication: anyone who can "
                               "reach it could use this server; pass --auth-dir DIR (CURVE keys) or, on a trusted "
                               "network, --insecure")

    def session_limit(self, user: str | None) -> int:
        """Sessions one user may hold: their quota, else (with authentication) half the
        slots, so that no single user can lock the others out."""
        quota = self.user_quotas.get(user, self.quotas).sessions if user is not None else self.quotas.sessions
        if quota is not None:
            return min(quota, self.max_sessions)
        return max(1, self.max_sessions // 2) if self.auth_dir is not None else self.max_sessions

    def user_upload_limit(self) -> int | None:
        """Uploads one user may hold; None without authentication, where every client is the
        same anonymous user and only max_uploads applies (as with sessions)."""
        return min(self.max_user_uploads, self.max_uploads) if self.auth_dir is not None else None

    def benchmark_folder(self) -> str | None:
        """The pairs folder workers and jobs are told to score on, absolute (None: the shipped one)."""
        return None if self.benchmark_dir is None else str(self.benchmark_dir.resolve())


@dataclass(frozen=True)
class Setting:
    """One declared setting, as the flags, the file reader and the docs see it."""

    name: str
    rule: Rule
    help: str
    aliases: tuple[str, ...]
    metavar: str | None

    @property
    def flags(self) -> tuple[str, ...]:
        """Its flag spellings, the canonical one first; none for a file-only setting."""
        if self.rule.parse is None and not self.rule.switch:
            return ()
        return ("--" + self.name.replace("_", "-"), *self.aliases)

    @property
    def spelled(self) -> str:
        """How messages name it: its flag, else its TOML key."""
        return self.flags[0] if self.flags else self.name

    def default(self) -> Any:
        found = next(f for f in fields(ServerConfig) if f.name == self.name)
        return found.default if found.default_factory is MISSING else found.default_factory()

    def shown_default(self) -> str:
        """The default as the docs and --help write it (TOML spelling for booleans)."""
        default = self.default()
        if default is None or (isinstance(default, (dict, frozenset)) and not default):
            return "none"
        if isinstance(default, bool):
            return str(default).lower()
        if isinstance(default, (JobLimits, Quota)):
            values = [f"{f.name} = {getattr(default, f.name)}" for f in fields(default)
                      if getattr(default, f.name) is not None]
            return ", ".join(values) or "none"
        return str(default)


SETTINGS = tuple(Setting(f.name, **f.metadata) for f in fields(ServerConfig))
SETTINGS_BY_NAME = {entry.name: entry for entry in SETTINGS}


def read_config_file(path: Path) -> dict[str, Any]:
    """The settings a TOML file gives, by name, still unchecked (`load_config` checks them);
    SettingError for a key that is no setting, OSError or TOMLDecodeError (a ValueError) for
    a file that cannot be read."""
    with open(path, "rb") as f:
        table = tomllib.load(f)
    unknown = sorted(set(table) - set(SETTINGS_BY_NAME))
    if unknown:
        others = f" (nor are {', '.join(unknown[1:])})" if len(unknown) > 1 else ""
        raise SettingError(unknown[0], f"is no setting{others}; known: {sorted(SETTINGS_BY_NAME)}", origin=path)
    return table


def load_config(path: Path | None = None, given: Mapping[str, Any] | None = None) -> ServerConfig:
    """The defaults, overridden by the file at `path`, overridden by `given` (the flags); a
    SettingError about a value from the file names the file."""
    from_file = read_config_file(path) if path is not None else {}
    given = dict(given or {})
    try:
        return ServerConfig(**{**from_file, **given})
    except SettingError as error:
        if path is not None and error.setting in from_file and error.setting not in given:
            raise SettingError(error.setting, error.problem, origin=path) from None
        raise


def settings_markdown() -> str:
    """The README's table of settings, one row per setting, from the declared table."""
    rows = ["| setting (TOML key) | flag | default | value | what it does |", "| --- | --- | --- | --- | --- |"]
    for entry in SETTINGS:
        flags = ", ".join(f"`{flag}`" for flag in entry.flags) or "(file only)"
        default = entry.shown_default()
        default = f"`{default}`" if entry.flags and default != "none" else default
        rows.append(f"| `{entry.name}` | {flags} | {default} | {entry.rule.describe} | {entry.help} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(settings_markdown(), end="")
