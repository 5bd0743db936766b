"""Print the server install's requirements (install_requires and the RUNTIME_EXTRAS: the
simulator and model stack, ONNX checkpoints, leaderboard reports) from setup.cfg, one per line:
docker/Dockerfile installs them, pinned by requirements.lock, in a
layer of their own before the project's source or wheel exists."""
from __future__ import annotations

import configparser
import sys

RUNTIME_EXTRAS = ("server", "onnx", "report")  # scripts/install_runtime.sh installs the wheel with these


def server_requirements(setup_cfg: str) -> list[str]:
    config = configparser.ConfigParser()
    if not config.read(setup_cfg):
        raise SystemExit(f"cannot read {setup_cfg}")
    extras = config["options.extras_require"]
    values = [config["options"]["install_requires"], *(extras[name] for name in RUNTIME_EXTRAS)]
    return [line.strip() for value in values for line in value.splitlines() if line.strip()]


if __name__ == "__main__":
    print("\n".join(server_requirements(sys.argv[1])))
