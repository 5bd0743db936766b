"""The installed package finds its assets, says so when they are missing, has one version
and records where it came from. (scripts/wheel_smoke.sh checks the same from a built wheel
installed outside the checkout.)"""
from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import pytest

import cw_client
from cw_server import provenance
from cw_server.cli.tasks import task_rows
from cw_server.data.pairs import OFFSETS, load_pairs, read_manifest
from cw_server.paths import MissingAssetError, require

ROOT = Path(__file__).resolve().parents[1]


def test_a_missing_asset_names_the_file_and_how_to_install(tmp_path):
    missing = tmp_path / "robots" / "panda.urdf"
    with pytest.raises(MissingAssetError, match=re.escape(str(missing))) as raised:
        require(missing)
    assert isinstance(raised.value, FileNotFoundError)  # existing FileNotFoundError handlers still see it
    assert "pip install" in str(raised.value)


def test_a_missing_benchmark_manifest_is_a_missing_asset(tmp_path):
    with pytest.raises(MissingAssetError, match="cw-server pairs build --write"):
        read_manifest(tmp_path / "MANIFEST.json")


def test_without_the_asset_package_the_server_refuses_to_start_and_says_why():
    code = "import sys; sys.modules['cw_assets'] = None; from cw_server.cli.main import main; main(['tasks'])"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode != 0
    assert "MissingAssetError" in result.stderr and "'cw_assets' is not installed" in result.stderr
    assert "pip install" in result.stderr


def test_the_tasks_table_reports_the_pairs_the_shipped_files_hold():
    rows = {row["task"]: row for row in task_rows()}
    benchmark = read_manifest()["tasks"]
    assert benchmark and set(benchmark) <= set(rows)
    for task in benchmark:
        pairs = load_pairs(task)
        counts = {str(offset): len(pairs.with_offset(offset)) for offset in OFFSETS}
        assert rows[task]["pairs_per_offset"] == counts, task


def test_the_cli_prints_a_missing_asset_as_one_line(tmp_path, monkeypatch, capsys):
    from cw_server.cli import main as cli_main

    monkeypatch.setattr(cli_main.tasks, "read_manifest", lambda: read_manifest(tmp_path / "MANIFEST.json"))
    assert cli_main.main(["tasks"]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"cw-server: no benchmark manifest at {tmp_path / 'MANIFEST.json'}")
    assert error.count("\n") == 1  # one line, no traceback


def test_the_version_is_written_once():
    assert importlib.metadata.version("contactworld-pybullet") == cw_client.__version__
    assert provenance.software_versions()["contactworld_pybullet"] == cw_client.__version__


def test_an_installed_package_takes_its_commit_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "REPO_ROOT", tmp_path)  # as in site-packages: no .git
    monkeypatch.delenv(provenance.GIT_COMMIT_ENV, raising=False)
    assert provenance.software_versions()["git_commit"] is None
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "0123abc")
    versions = provenance.software_versions()
    assert versions["git_commit"] == "0123abc" and versions["git_dirty"] is None


def test_in_a_checkout_git_wins_over_the_environment(monkeypatch):
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "from-the-environment")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
    assert provenance.git_commit() == head.stdout.strip()


def test_the_package_metadata_carries_the_licences_of_what_it_ships():
    distribution = importlib.metadata.distribution("contactworld-pybullet")
    assert distribution.metadata["License"] == "MIT"
    assert set(distribution.metadata.get_all("License-File") or []) == {
        "LICENSE", "NOTICE", "assets/robots/panda/LICENSE.txt", "assets/tactile/taxim_gelsight_r15/LICENSE.md"}
    assert "Apache License" in (ROOT / "assets/robots/panda/LICENSE.txt").read_text()
    assert "MIT License" in (ROOT / "assets/tactile/taxim_gelsight_r15/LICENSE.md").read_text()
