"""One small collected dataset shared by the export tests (two seeded expert episodes of
insertion_usb with a camera, the point cloud and the right finger's three tactile kinds),
and its LeRobot export."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import (
    FRONT,
    POINTCLOUD,
    RIGHT,
    tactile_depth_key,
    tactile_force_field_key,
    tactile_rgb_key,
)
from cw_server.cli.main import main
from cw_server.data.collector import CollectConfig, collect

TASK = "insertion_usb"
MODALITIES = (FRONT, POINTCLOUD, tactile_force_field_key(RIGHT), tactile_rgb_key(RIGHT), tactile_depth_key(RIGHT))


@pytest.fixture(scope="session")
def collected(tmp_path_factory):
    """The dataset folder (our collector's layout), written once per test session."""
    path = tmp_path_factory.mktemp("collected") / "demos"
    collect(CollectConfig(TASK, path, episodes=2, modalities=MODALITIES), stream=None)
    return path


@pytest.fixture(scope="session")
def lerobot_export(collected, tmp_path_factory):
    """`cw-server export-lerobot` of the shared collection (needs the lerobot extra)."""
    pytest.importorskip("av", reason="the lerobot extra (PyAV) is not installed")
    pytest.importorskip("pyarrow", reason="the lerobot extra (pyarrow) is not installed")
    out = tmp_path_factory.mktemp("lerobot") / "usb"
    assert main(["export-lerobot", str(collected), "--out", str(out), "--quiet"]) == 0
    return out


def state_field(dataset, name: str) -> np.ndarray:
    """One SimState field of a collected dataset's state vectors, located by the manifest's
    field list (independently of the exporter's own reading)."""
    states, offset = np.asarray(dataset.data["state"][:]), 0
    for field, size in dataset.manifest["state_fields"]:
        if field == name:
            return states[:, offset:offset + size]
        offset += size
    raise KeyError(name)
