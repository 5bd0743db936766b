"""Where `cw` finds its server: command line, then environment, then a config file.

    CW_SERVER       server address (tcp://host:port)
    CW_KEY          this user's NAME.key_secret (CURVE)
    CW_SERVER_KEY   the server's public key: its server.key file or z85 text
    CW_CONFIG       config file (default ~/.config/cw/config.toml) with the same three
                    settings as `server`, `key` and `server_key`

so that `--server` need not be given on every call.
"""
from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from cw_client.protocol import DEFAULT_ADDRESS

DEFAULT_CONFIG = Path("~/.config/cw/config.toml")
FIELDS = {"server": "CW_SERVER", "key": "CW_KEY", "server_key": "CW_SERVER_KEY"}


@dataclass(frozen=True)
class Settings:
    server: str = DEFAULT_ADDRESS
    key: str | None = None
    server_key: str | None = None


def load_settings(environ: Mapping[str, str] | None = None, **given: str | None) -> Settings:
    """`given` (command-line values, None when absent) over the environment over the file."""
    environ = os.environ if environ is None else environ
    path = Path(environ.get("CW_CONFIG") or DEFAULT_CONFIG).expanduser()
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
