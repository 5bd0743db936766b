"""Where the shipped assets live: the one place that resolves them.

The top-level `assets/` folder is installed as the package `cw_assets` (setup.py maps it),
so importlib.resources finds it in a checkout installed with `pip install -e .` and in an
installed wheel alike, never by guessing a path beside the source. PyBullet and numpy need
real files, so the package must sit on a file system (not inside a zip).

A missing asset is a broken install, not a user error: `MissingAssetError` names the file and
how to install, and callers let it propagate (it is a FileNotFoundError, so handlers of that
keep working).
"""
from __future__ import annotations

import importlib.resources
from pathlib import Path

ASSET_PACKAGE = "cw_assets"
INSTALL_HINT = ("install the package with its assets: `pip install .` or `pip install contactworld-pybullet[server]`; "
                "in a checkout, `bash scripts/install.sh` (or `pip install -e .` again if that install predates "
                "cw_assets)")


class MissingAssetError(FileNotFoundError):
    """A file the package ships is not installed where importlib.resources says it is."""


def _asset_root() -> Path:
    try:
        root = importlib.resources.files(ASSET_PACKAGE)
    except ModuleNotFoundError:
        raise MissingAssetError(f"the asset package {ASSET_PACKAGE!r} is not installed; {INSTALL_HINT}") from None
    if not isinstance(root, Path):
        raise MissingAssetError(f"the asset package {ASSET_PACKAGE!r} is not on a file system ({root!r}); "
                                f"PyBullet needs real files: {INSTALL_HINT}")
    return root


def require(path: Path) -> Path:
    """`path` if it exists, else MissingAssetError naming it and how to install."""
    if not path.exists():
        raise MissingAssetError(f"missing asset {path}; {INSTALL_HINT}")
    return path


ASSETS_DIR = _asset_root()
PANDA_URDF = ASSETS_DIR / "robots" / "panda" / "panda_gelsight.urdf"
TAXIM_TABLE = ASSETS_DIR / "tactile" / "taxim_gelsight_r15" / "polycalib.npz"
REFERENCE_CHECKPOINT = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"
REFERENCE_TASK = "insertion_usb"
