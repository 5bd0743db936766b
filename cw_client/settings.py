"""Where a client finds its server: explicit values, then environment, then a config file.

    CW_SERVER       server address (tcp://host:port)
    CW_KEY          this user's NAME.key_secret (CURVE)
    CW_SERVER_KEY   the server's public key: its server.key file or z85 text
    CW_CONFIG       config file (default ~/.config/cw/config.toml) with the same three
                    settings as `server`, `key` and `server_key`

so that neither `cw --server` nor `Client(address, ...)` need be spelt out on every call.
Each setting is resolved on its own: an explicit value (a `cw` option, a `Client`
argument) wins over its variable, which wins over the file; an empty variable counts as
unset, and a leading `~` is expanded everywhere. The C and Node.js clients
(cw_client/c, cw_client/js) implement this same order with the same names, reading the
file's `name = "text"` lines, so all three print the same `settings_text` for one
environment.
"""
from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

from cw_client.shared.protocol import DEFAULT_ADDRESS

DEFAULT_CONFIG = Path("~/.config/cw/config.toml")
FIELDS = {"server": "CW_SERVER", "key": "CW_KEY", "server_key": "CW_SERVER_KEY"}


@dataclass(frozen=True)
class Settings:
    server: str = DEFAULT_ADDRESS
    key: str | None = None
    server_key: str | None = None


def config_path(environ: Mapping[str, str] | None = None) -> Path:
    """The config file a client reads: $CW_CONFIG, else ~/.config/cw/config.toml."""
    environ = os.environ if environ is None else environ
    return Path(environ.get("CW_CONFIG") or DEFAULT_CONFIG).expanduser()


def load_settings(environ: Mapping[str, str] | None = None, **given: str | None) -> Settings:
    """`given` (command-line values or arguments, None when absent) over the environment
    over the file; ValueError for a file with settings this client does not know (a
    misspelt `sever_key` must not silently mean "no key")."""
    environ = os.environ if environ is None else environ
    path = config_path(environ)
    from_file: dict = {}
    if path.is_file():
        with open(path, "rb") as f:
            from_file = tomllib.load(f)
        unknown = set(from_file) - set(FIELDS)
        if unknown:
            raise ValueError(f"{path}: unknown settings {sorted(unknown)}; known: {sorted(FIELDS)}")
    values = {}
    for name, variable in FIELDS.items():
        value = given.get(name) or environ.get(variable) or from_file.get(name)
        if value is not None:
            values[name] = os.path.expanduser(str(value))
    return Settings(**values)


def settings_text(settings: Settings, path: Path) -> str:
    """The resolved settings as config-file lines (unset ones left out; `\\` and `"` escaped),
    after a comment naming the file: what `cw settings`, `cw_episode --print-settings` and
    `episode.mjs --print-settings` print, so a user sees which server and keys a client
    will use."""
    lines = [f"# config file: {path}{'' if path.is_file() else ' (not found)'}"]
    for field in fields(settings):
        value = getattr(settings, field.name)
        if value is not None:
            quoted = value.replace("\\", "\\\\").replace('"', '\\"')
            lines.append(f'{field.name} = "{quoted}"')
    return "\n".join(lines)
