"""pybullet's C banners ("pybullet build time", "argv[0]=") never reach a command's output."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from cw_server.sim.bullet import silenced_native_output

ROOT = Path(__file__).resolve().parents[2]
BANNERS = ("pybullet build time", "argv[0]=")


def test_silencing_hides_descriptor_writes_and_restores_them(capfd):
    os.write(1, b"before\n")
    with silenced_native_output():
        os.write(1, b"hidden out\n")
        os.write(2, b"hidden err\n")
    os.write(2, b"after\n")
    out, err = capfd.readouterr()
    assert out == "before\n" and err == "after\n"


def test_a_command_and_a_simulating_process_print_no_banner():
    code = ("from cw_server import make_env\n"
            "env = make_env('insertion_usb', modalities=('pointcloud',), seed=0)\n"
            "env.reset(); env.close(); print('done')\n")
    for argv in ([sys.executable, "-c", code], [sys.executable, "-m", "cw_server.cli.main", "tasks"]):
        result = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert result.returncode == 0, result.stderr
        output = result.stdout + result.stderr
        assert output.strip(), "the command printed nothing at all: the silencing swallowed real output"
        assert not [banner for banner in BANNERS if banner in output], output[:500]
