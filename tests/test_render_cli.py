"""`cw-server render` writes a PNG per modality and a contact sheet of a real contact state."""
from __future__ import annotations

import numpy as np
from PIL import Image

from cw_client.shared.modalities import ALL_MODALITIES
from cw_server.cli.main import main


def test_render_writes_every_modality_and_a_contact_sheet(tmp_path, capsys):
    assert main(["render", "--task", "insertion_usb", "--out", str(tmp_path)]) == 0
    for key in ALL_MODALITIES + ("contact_sheet",):
        image = np.asarray(Image.open(tmp_path / f"{key}.png"))
        assert image.ndim == 3 and image.shape[2] == 3 and image.std() > 1.0, key
    assert "normal force" in capsys.readouterr().out
