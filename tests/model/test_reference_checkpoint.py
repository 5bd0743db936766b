"""The shipped reference checkpoint loads in the safe format and is the one documented."""
from __future__ import annotations

import json

from cw_server.model.checkpoint import load_checkpoint
from cw_server.paths import ASSETS_DIR

REFERENCE = ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff"
SHA256 = "2f3103a2031babd91784382629e1149b0b8f2ae538db99c1b96f8792385e24d0"


def test_the_reference_checkpoint_loads_and_matches_its_documented_hash_and_score():
    loaded = load_checkpoint(REFERENCE, expected_sha256=SHA256)
    assert loaded.metadata["task"] == "insertion_usb"
    assert loaded.config.modalities == ("pointcloud", "tactile_force_field_right")
    assert SHA256 in (ASSETS_DIR / "reference" / "README.md").read_text()
    score = json.loads((ASSETS_DIR / "reference" / "insertion_usb_pointcloud_ff.score.json").read_text())
    assert score["format"] == "contactworld-metrics/1"
    assert score["submission"]["checkpoint_sha256"] == SHA256 == score["provenance"]["checkpoint_sha256"]
    assert abs(score["overall"]["success_rate"]["mean"] - 0.15) < 1e-9
    assert [score["per_offset"][o]["success_rate"]["mean"] for o in ("12", "24", "36", "48")] == [0.44, 0.12, 0.04, 0.0]
