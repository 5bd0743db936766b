"""Where a client finds its server, offline: explicit values over CW_SERVER / CW_KEY /
CW_SERVER_KEY over the config file over the defaults, and `cw settings`, which prints what
every client (Python, C, Node.js: tests/c_client, tests/js_client) resolves."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cw_client.cli import main
from cw_client.client import Client
from cw_client.settings import FIELDS, Settings, config_path, load_settings, settings_text
from cw_client.shared.protocol import DEFAULT_ADDRESS

FILE = 'server = "tcp://file:1"  # a comment\nkey = \'~/file.key_secret\'\n\nserver_key = "file\\\\server \\"key\\""\n'


def clean_environment(tmp_path: Path, **values: str) -> dict[str, str]:
    """os.environ without the client's variables, plus VALUES (CW_CONFIG in TMP_PATH by default)."""
    environ = {k: v for k, v in os.environ.items() if k not in (*FIELDS.values(), "CW_CONFIG")}
    return {**environ, "CW_CONFIG": str(tmp_path / "absent.toml"), **values}


def test_each_setting_comes_from_the_first_place_that_has_it(tmp_path):
    config = tmp_path / "cw.toml"
    config.write_text(FILE)
    home = os.path.expanduser("~")
    from_file = load_settings(clean_environment(tmp_path, CW_CONFIG=str(config)))
    assert from_file == Settings(server="tcp://file:1", key=f"{home}/file.key_secret",
                                 server_key='file\\server "key"')
    environ = clean_environment(tmp_path, CW_CONFIG=str(config), CW_SERVER="tcp://env:2", CW_KEY="")
    mixed = load_settings(environ, server_key="given.key")
    # the variable over the file, an empty variable as unset, a given value over both
    assert mixed == Settings(server="tcp://env:2", key=f"{home}/file.key_secret", server_key="given.key")
    assert load_settings(clean_environment(tmp_path)) == Settings(server=DEFAULT_ADDRESS)


def test_a_misspelt_setting_in_the_file_is_an_error_not_a_missing_key(tmp_path):
    config = tmp_path / "cw.toml"
    config.write_text('server = "tcp://x:1"\nsever_key = "k"\n')
    with pytest.raises(ValueError, match=r"unknown settings \['sever_key'\]"):
        load_settings(clean_environment(tmp_path, CW_CONFIG=str(config)))


def isolate(monkeypatch, tmp_path: Path, **values: str) -> None:
    """This process's environment as `clean_environment` makes it."""
    for name in (*FIELDS.values(), "CW_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    for name, value in clean_environment(tmp_path, **values).items():
        monkeypatch.setenv(name, value)


def test_client_takes_what_it_is_not_given_from_the_settings(tmp_path, monkeypatch):
    isolate(monkeypatch, tmp_path, CW_SERVER="tcp://env:3")
    assert Client().address == "tcp://env:3"
    assert Client("tcp://given:4").address == "tcp://given:4"
    assert Client(settings=Settings()).address == DEFAULT_ADDRESS  # the environment ignored
    monkeypatch.setenv("CW_KEY", str(tmp_path / "me.key_secret"))
    with pytest.raises(ValueError, match="only the client key is set"):
        Client()


def test_cw_settings_prints_the_resolved_settings_and_the_file(tmp_path):
    config = tmp_path / "cw.toml"
    config.write_text(FILE)
    environ = clean_environment(tmp_path, CW_CONFIG=str(config), CW_SERVER="tcp://env:2")
    result = subprocess.run([sys.executable, "-m", "cw_client.cli", "settings", "--key", "/given.key_secret"],
                            capture_output=True, text=True, env=environ, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [f"# config file: {config}", 'server = "tcp://env:2"',
                                          'key = "/given.key_secret"', 'server_key = "file\\\\server \\"key\\""']
    assert settings_text(load_settings(environ, key="/given.key_secret"), config) == result.stdout.rstrip("\n")


def test_cw_settings_names_a_missing_config_file(tmp_path, capsys, monkeypatch):
    isolate(monkeypatch, tmp_path)
    assert config_path() == tmp_path / "absent.toml"
    assert main(["--server", "tcp://before:1", "settings"]) == 0
    assert capsys.readouterr().out.splitlines() == [f"# config file: {tmp_path / 'absent.toml'} (not found)",
                                                    'server = "tcp://before:1"']


def settings_cases(tmp_path: Path) -> list[dict[str, str]]:
    """Environments whose resolved settings every client must print alike (`cw settings`,
    `cw_episode --print-settings`, `episode.mjs --print-settings`): defaults only, a file
    only (with comments, both quotings and escapes), variables over the file with an empty
    one, and a folder where the file should be."""
    config = tmp_path / "cw.toml"
    config.write_text(FILE)
    (tmp_path / "a folder.toml").mkdir()
    return [clean_environment(tmp_path),
            clean_environment(tmp_path, CW_CONFIG=str(config)),
            clean_environment(tmp_path, CW_CONFIG=str(config), CW_SERVER="tcp://env:2", CW_KEY="",
                              CW_SERVER_KEY="~/env.key"),
            clean_environment(tmp_path, CW_CONFIG=str(tmp_path / "a folder.toml"), CW_KEY="~")]


def cw_settings(environ: dict[str, str]) -> str:
    """What `cw settings` prints in ENVIRON."""
    result = subprocess.run([sys.executable, "-m", "cw_client.cli", "settings"], capture_output=True, text=True,
                            env=environ, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_the_cases_resolve_as_documented(tmp_path):
    home = os.path.expanduser("~")
    printed = [cw_settings(environ).splitlines()[1:] for environ in settings_cases(tmp_path)]
    assert printed == [
        [f'server = "{DEFAULT_ADDRESS}"'],
        ['server = "tcp://file:1"', f'key = "{home}/file.key_secret"', 'server_key = "file\\\\server \\"key\\""'],
        ['server = "tcp://env:2"', f'key = "{home}/file.key_secret"', f'server_key = "{home}/env.key"'],
        [f'server = "{DEFAULT_ADDRESS}"', f'key = "{home}"']]
