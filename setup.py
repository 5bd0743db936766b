"""setup.cfg holds the metadata; this file only adds the top-level `assets/` folder as the
package `cw_assets`, so that the wheel carries the assets and `cw_server.paths` finds them
through importlib.resources (setup.cfg's `packages = find:` names folders by their own name)."""
from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["cw_client*", "cw_server*"]), "cw_assets"],
    package_dir={"cw_assets": "assets"},
)
