"""The client package stays thin and its CLI describes the modalities."""
from __future__ import annotations

import json
import subprocess
import sys


def test_client_imports_neither_torch_nor_pybullet():
    code = ("import sys, cw_client, cw_client.cli, cw_client.modalities; "
            "bad = [m for m in ('torch', 'pybullet', 'open3d', 'gymnasium', 'cw_server') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout


def test_no_client_module_imports_torch_pybullet_gymnasium_or_the_server():
    code = ("import pkgutil, importlib, sys, cw_client; "
            "names = [m.name for m in pkgutil.walk_packages(cw_client.__path__, 'cw_client.')]; "
            "[importlib.import_module(n) for n in names]; "
            "bad = [m for m in ('torch', 'pybullet', 'gymnasium', 'cw_server') if m in sys.modules]; "
            "print(len(names), bad); sys.exit(1 if bad or len(names) < 10 else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_cw_modalities_lists_the_six_observations_per_finger(capsys):
    from cw_client.cli import main

    assert main(["modalities", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    keys = {row["key"]: row for row in rows}
    assert keys["pointcloud"]["shape"] == [1024, 6] and keys["pointcloud"]["dtype"] == "<f4"
    assert keys["tactile_force_field_left"]["shape"] == [10, 14, 3]
    assert keys["wrist"]["dtype"] == "|u1"
    assert len(rows) == 9
