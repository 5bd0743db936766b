"""The declared table of server settings drives the flags, the TOML file, the checks and the
README: every flag spelling (old ones included) sets its setting, a flag beats the file and
the file beats the default, a bad value is a SettingError naming its setting however it came
in, and the README's table is the generated one, listing every setting."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from cw_client.shared.protocol import MAX_MESSAGE_BYTES
from cw_server.cli import serve
from cw_server.cli.main import main as cw_server
from cw_server.service.config import SETTINGS, ServerConfig, SettingError, load_config, settings_markdown
from cw_server.service.limits import JobLimits

README = Path(__file__).resolve().parents[2] / "README.md"
TABLE = re.compile(r"<!-- server settings: generated .*?-->\n(.*?)<!-- end of server settings -->", re.DOTALL)

# A valid flag text for every setting that has a flag, and the value it must become.
EXAMPLES = {
    "bind": ("tcp://127.0.0.1:6000", "tcp://127.0.0.1:6000"),
    "state_dir": ("somewhere", Path("somewhere")),
    "auth_dir": ("keys", Path("keys")),
    "insecure": (None, True),
    "benchmark_dir": ("test-split", Path("test-split")),
    "max_sessions": ("3", 3),
    "idle_timeout_s": ("0.3", 0.3),
    "spare_workers": ("0", 0),
    "job_parallel": ("2", 2),
    "job_threads": ("1", 1),
    "job_retries": ("0", 0),
    "validators": ("3", 3),
    "validate_timeout_s": ("2.5", 2.5),
    "backend": ("ray", "ray"),
    "ray_address": ("127.0.0.1:6379", "127.0.0.1:6379"),
    "max_upload_bytes": ("1000", 1000),
    "max_uploads": ("3", 3),
    "max_user_uploads": ("2", 2),
    "upload_chunk_bytes": ("512", 512),
    "reply_cache_bytes": ("100000", 100_000),
    "reply_cache_client_bytes": ("70000", 70_000),
    "max_unread_reply_bytes": ("1", 1),
    "poll_ms": ("50", 50),
    "log_file": ("server.log", Path("server.log")),
    "log_max_bytes": ("8192", 8192),
    "audit_max_bytes": ("4096", 4096),
    "log_backups": ("1", 1),
}


def parse(*argv: str) -> dict[str, object]:
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    return serve.given(parser.parse_args(argv))


def test_the_readme_table_is_the_generated_one_and_lists_every_setting():
    found = TABLE.search(README.read_text())
    assert found, "README.md lost its server settings block"
    assert found.group(1) == settings_markdown(), "regenerate it: .venv/bin/python -m cw_server.service.config"
    listed = re.findall(r"^\| `([a-z_]+)` \|", found.group(1), flags=re.MULTILINE)
    assert listed == [setting.name for setting in SETTINGS]


def test_every_flag_spelling_sets_its_setting_and_only_given_flags_count():
    assert parse() == {}
    flagged = [setting for setting in SETTINGS if setting.flags]
    assert {setting.name for setting in flagged} == set(EXAMPLES)
    for setting in flagged:
        text, value = EXAMPLES[setting.name]
        for flag in setting.flags:
            argv = (flag,) if text is None else (flag, text)
            assert parse(*argv) == {setting.name: value}, flag


def test_the_old_flag_spellings_still_work():
    assert parse("--idle-timeout", "5", "--auth", "k", "--benchmark", "b") == {
        "idle_timeout_s": 5.0, "auth_dir": Path("k"), "benchmark_dir": Path("b")}


def test_a_flag_beats_the_file_and_the_file_beats_the_default(tmp_path):
    path = tmp_path / "server.toml"
    path.write_text('max_sessions = 3\njob_threads = 4\nstate_dir = "from-file"\nidle_timeout_s = 30\n'
                    '[limits]\nmax_seeds = 2\n')
    config = load_config(path, parse("--max-sessions", "5"))
    assert (config.max_sessions, config.job_threads, config.state_dir) == (5, 4, Path("from-file"))
    assert config.idle_timeout_s == 30.0 and isinstance(config.idle_timeout_s, float)
    assert config.limits == JobLimits(max_seeds=2)
    assert config.job_parallel == ServerConfig().job_parallel == 1


@pytest.mark.parametrize("setting, value, problem", [
    ("max_sessions", 0, "--max-sessions must be an int >= 1; got 0"),
    ("max_sessions", True, "--max-sessions must be an int >= 1; got True"),
    ("idle_timeout_s", -1, "--idle-timeout-s must be a number > 0; got -1"),
    ("backend", "slurm", "--backend must be one of local, ray; got 'slurm'"),
    ("bind", "127.0.0.1:5555", "--bind must be a ZeroMQ address"),
    ("upload_chunk_bytes", MAX_MESSAGE_BYTES, "--upload-chunk-bytes must be an int in [1, "),
    ("state_dir", 5, "--state-dir must be a path; got 5"),
    ("admins", "alice", "admins must be a list of user names"),
    ("quotas", {"sesions": 1}, "quotas [quotas] has unknown keys ['sesions']"),
])
def test_a_bad_value_is_refused_naming_its_setting(setting, value, problem):
    with pytest.raises(SettingError) as refused:
        ServerConfig(**{setting: value})
    assert refused.value.setting == setting and str(refused.value).startswith(problem)


def test_settings_that_depend_on_each_other_are_checked_together(tmp_path):
    with pytest.raises(SettingError, match="--ray-address needs --backend ray") as refused:
        ServerConfig(ray_address="127.0.0.1:6379")
    assert refused.value.setting == "ray_address"
    with pytest.raises(SettingError, match="refusing to bind without authentication") as refused:
        ServerConfig(bind="tcp://0.0.0.0:5555")
    assert refused.value.setting == "bind"
    assert ServerConfig(bind="tcp://0.0.0.0:5555", insecure=True).insecure
    assert ServerConfig(bind="tcp://0.0.0.0:5555", auth_dir=tmp_path).auth_dir == tmp_path


def test_a_bad_value_in_the_file_names_the_file_and_its_key(tmp_path):
    path = tmp_path / "server.toml"
    path.write_text("max_sessions = 0\n")
    with pytest.raises(SettingError) as refused:
        load_config(path)
    assert str(refused.value) == f"{path}: max_sessions must be an int >= 1; got 0"
    assert load_config(path, {"max_sessions": 2}).max_sessions == 2  # the flag's value is the one checked
    path.write_text("max_session = 2\nspare_worker = 0\n")
    with pytest.raises(SettingError, match=r"max_session is no setting \(nor are spare_worker\); known: \["):
        load_config(path)


def test_serve_refuses_a_bad_setting_before_binding(tmp_path, capsys):
    assert cw_server(["serve", "--state-dir", str(tmp_path / "state"), "--max-sessions", "0"]) == 2
    assert capsys.readouterr().err == "cw-server serve: --max-sessions must be an int >= 1; got 0\n"
    assert not (tmp_path / "state").exists()  # nothing was created
