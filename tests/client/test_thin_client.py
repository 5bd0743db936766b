"""The client package stays thin and its CLI describes the modalities."""
from __future__ import annotations

import json
import subprocess
import sys


def test_client_imports_neither_torch_nor_pybullet():
    code = ("import sys, cw_client, cw_client.cli, cw_client.shared.modalities; "
            "bad = [m for m in ('torch', 'pybullet', 'open3d', 'gymnasium', 'cw_server') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout


# Run first in a subprocess: gymnasium cannot be imported, as where it is not installed.
HIDE_GYMNASIUM = """
import sys
class Hidden:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "gymnasium":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Hidden())
"""
WALK = ("import pkgutil, importlib, sys, cw_client; "
        "names = [m.name for m in pkgutil.walk_packages(cw_client.__path__, 'cw_client.')]; "
        "failed = {}\n"
        "for name in names:\n"
        "    try: importlib.import_module(name)\n"
        "    except ImportError as error: failed[name] = error.name\n"
        "bad = [m for m in ('torch', 'pybullet', 'open3d', 'cw_server') if m in sys.modules]; "
        "print(len(names), bad, failed, 'gymnasium' in sys.modules); sys.exit(1 if bad or len(names) < 10 else 0)")


def walk(hide_gymnasium: bool) -> str:
    """Import every cw_client module in a fresh interpreter; its summary line."""
    code = (HIDE_GYMNASIUM if hide_gymnasium else "") + WALK
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout.strip()


def test_no_client_module_imports_torch_pybullet_or_the_server():
    assert walk(hide_gymnasium=False).endswith("[] {} True")  # gymnasium, where installed, is used


def test_without_gymnasium_every_client_module_but_its_registration_imports():
    """The thin install: only the Gymnasium ids need gymnasium; RemoteEnv and spaces do not."""
    assert walk(hide_gymnasium=True).endswith("[] {'cw_client.gym_registration': 'gymnasium'} False")


def test_without_gymnasium_a_remote_env_plays_on_the_stand_in_spaces(live_server):
    code = HIDE_GYMNASIUM + f"""
import numpy as np
from cw_client.client import Client
from cw_client.remote_env import RemoteEnv
from cw_client.spaces import Box, Dict
with Client({live_server.address!r}, timeout_s=60.0) as client, RemoteEnv(client, "insertion_usb", 12, 0) as env:
    assert type(env).__mro__[1] is object, "no gymnasium.Env base without gymnasium"
    assert isinstance(env.action_space, Box) and isinstance(env.observation_space, Dict)
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs), "the reset observation is in its space"
    env.action_space.seed(0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and info["t"] == 1 and not truncated
print(env.record["steps"], "gymnasium" in sys.modules)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.split() == ["1", "False"]


def test_cw_modalities_lists_the_six_observations_per_finger(capsys):
    from cw_client.cli import main

    assert main(["modalities", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    keys = {row["key"]: row for row in rows}
    assert keys["pointcloud"]["shape"] == [1024, 6] and keys["pointcloud"]["dtype"] == "<f4"
    assert keys["tactile_force_field_left"]["shape"] == [10, 14, 3]
    assert keys["wrist"]["dtype"] == "|u1"
    assert len(rows) == 9
