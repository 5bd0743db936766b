"""A checkpoint's identity is its content (task, config, tensors), not its archive's bytes."""
from __future__ import annotations

import io
import json
import tarfile

import pytest
import torch

from cw_client.shared.modalities import POINTCLOUD
from cw_server.model.checkpoint import checkpoint_sha256, load_checkpoint, pack_checkpoint, save_checkpoint
from cw_server.model.config import ModelConfig
from cw_server.model.identity import content_hash, identify
from cw_server.model.world_model import WorldModel

CONFIG = ModelConfig(visual=POINTCLOUD, tactile="none", action_dim=6, latent_dim=8, pointnet_widths=(8, 8, 8))


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    torch.manual_seed(0)
    return save_checkpoint(WorldModel(CONFIG), tmp_path_factory.mktemp("ckpt") / "model", {"note": "tiny"},
                           task="insertion_usb")


def _tar(members: list[tuple[str, bytes]], mtime: int, path) -> None:
    with tarfile.open(path, "w", format=tarfile.GNU_FORMAT) as tf:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.uid, info.uname = len(data), mtime, 1000, "someone"
            tf.addfile(info, io.BytesIO(data))


def test_two_archives_of_the_same_content_have_one_identity(folder, tmp_path):
    config, weights = (folder / "config.json").read_bytes(), (folder / "model.safetensors").read_bytes()
    _tar([("config.json", config), ("model.safetensors", weights)], 1_700_000_000, tmp_path / "a.tar")
    _tar([("model.safetensors", weights), ("config.json", config)], 1_800_000_000, tmp_path / "b.tar")
    pack_checkpoint(folder, tmp_path / "c.tar")
    paths = [tmp_path / "a.tar", tmp_path / "b.tar", tmp_path / "c.tar", folder]
    assert len({checkpoint_sha256(p) for p in paths[:3]}) == 3  # the bytes differ
    summaries = [identify(p) for p in paths]
    assert len({s.content_hash for s in summaries}) == 1  # the content does not
    assert summaries[0].modalities == (POINTCLOUD,) and summaries[0].latent_dim == 8
    assert summaries[0].parameters == sum(p.numel() for p in WorldModel(CONFIG).parameters())
    assert summaries[0].task == "insertion_usb"


def test_provenance_is_not_identity_but_weights_task_and_config_are(folder, tmp_path):
    base = content_hash(load_checkpoint(folder))
    manifest = json.loads((folder / "config.json").read_text())
    weights = (folder / "model.safetensors").read_bytes()

    def variant(name: str, change) -> str:
        data = json.loads(json.dumps(manifest))
        change(data)
        _tar([("config.json", json.dumps(data).encode()), ("model.safetensors", weights)], 0, tmp_path / name)
        return content_hash(load_checkpoint(tmp_path / name))

    assert variant("provenance.tar", lambda d: d["provenance"].update(note="edited")) == base
    assert variant("task.tar", lambda d: d.update(task="insertion_peg")) != base
    assert variant("config.tar", lambda d: d["model"].update(plan_cost="visual")) != base
    model = WorldModel(CONFIG)
    model.load_state_dict(load_checkpoint(folder).model.state_dict())
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] += 1e-3
    changed = save_checkpoint(model, tmp_path / "changed", {"note": "tiny"}, task="insertion_usb")
    assert content_hash(load_checkpoint(changed)) != base
