"""Where the shipped assets live, found relative to the source tree."""
from __future__ import annotations

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
PANDA_URDF = ASSETS_DIR / "robots" / "panda" / "panda_gelsight.urdf"
TAXIM_TABLE = ASSETS_DIR / "tactile" / "taxim_gelsight_r15" / "polycalib.npz"
REFERENCE_CHECKPOINT = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"
REFERENCE_TASK = "insertion_usb"
