"""Print the server install's requirements (install_requires and the `server` extra) from
setup.cfg, one per line: docker/Dockerfile installs them, pinned by requirements.lock, in a
layer of their own before the project's source or wheel exists."""
from __future__ import annotations

import configparser
import sys


def server_requirements(setup_cfg: str) -> list[str]:
    config = configparser.ConfigParser()
    if not config.read(setup_cfg):
        raise SystemExit(f"cannot read {setup_cfg}")
    values = config["options"]["install_requires"], config["options.extras_require"]["server"]
    return [line.strip() for value in values for line in value.splitlines() if line.strip()]


if __name__ == "__main__":
    print("\n".join(server_requirements(sys.argv[1])))
