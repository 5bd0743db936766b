"""Checkpoints from strangers: safetensors + JSON only, every malformed input refused with a type.

The pickle payloads here would create a marker file when unpickled (a control test proves
it); every test that feeds one to the loader asserts the typed error and that the marker
never appears.
"""
from __future__ import annotations

import builtins
import io
import json
import os
import pickle
import random
import struct
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from cw_client.shared.modalities import MODALITY_SPECS
from cw_server.model import checkpoint as ck
from cw_server.model.checkpoint import (
    CheckpointError,
    CheckpointTooLarge,
    ChecksumMismatch,
    MalformedCheckpoint,
    NonFiniteWeights,
    TensorMismatch,
    UnsafeCheckpoint,
    UnsupportedCheckpoint,
    load_checkpoint,
    pack_checkpoint,
    save_checkpoint,
    unpack_checkpoint,
    verify_sha256,
)
from cw_server.model.config import ModelConfig
from cw_server.model.world_model import WorldModel, compute_normalisation

CONFIG = ModelConfig(visual="pointcloud", tactile="force_field", action_dim=6, latent_dim=16, taxel_dim=8,
                     pointnet_widths=(8, 16, 32), cnn_widths=(4, 8, 8), image_size=32)
PROVENANCE = {"data": "/data/insertion_usb", "manifest_sha256": "0" * 64, "steps": 10, "seed": 0,
              "created": "2026-01-01T00:00:00+00:00", "git_commit": "0" * 40}  # fixed: deterministic bytes


# --- fixtures and helpers -----------------------------------------------------------------


def observation(seed: int, batch: int = 2) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return {key: torch.randn((batch, *MODALITY_SPECS[key].shape), generator=generator) * 0.1 + 0.3
            for key in CONFIG.modalities}


def make_model() -> WorldModel:
    torch.manual_seed(0)
    model = WorldModel(CONFIG)
    samples = {key: value.numpy() for key, value in observation(1, batch=4).items()}
    model.set_normalisation(compute_normalisation(samples))  # buffers that differ from a fresh model's
    return model.eval()


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    model = make_model()
    folder = save_checkpoint(model, tmp_path_factory.mktemp("ckpt") / "good", PROVENANCE, task="insertion_usb",
                             metrics={"success": 0.5})
    return model, folder


@pytest.fixture(scope="module")
def files(original):
    _, folder = original
    return (folder / "config.json").read_bytes(), (folder / "model.safetensors").read_bytes()


def write_folder(root: Path, config: bytes, weights: bytes, name: str = "ckpt", **extra: bytes) -> Path:
    folder = root / name
    folder.mkdir()
    (folder / "config.json").write_bytes(config)
    (folder / "model.safetensors").write_bytes(weights)
    for filename, data in extra.items():
        (folder / filename).write_bytes(data)
    return folder


def with_manifest(files, edit) -> bytes:
    manifest = json.loads(files[0])
    edit(manifest)
    return json.dumps(manifest).encode()


def split_safetensors(data: bytes) -> tuple[dict, bytes]:
    length = struct.unpack("<Q", data[:8])[0]
    return json.loads(data[8:8 + length]), data[8 + length:]


def join_safetensors(header: dict, body: bytes) -> bytes:
    raw = json.dumps(header).encode()
    return struct.pack("<Q", len(raw)) + raw + body


def tar_bytes(members: list[tuple[tarfile.TarInfo, bytes]], mode: str = "w") -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode=mode, format=tarfile.USTAR_FORMAT) as tf:
        for info, data in members:
            info.size = len(data) if info.isreg() else 0
            tf.addfile(info, io.BytesIO(data) if info.isreg() else None)
    return buffer.getvalue()


def tar_info(name: str, kind: bytes = tarfile.REGTYPE, link: str = "") -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, link
    return info


def zip_bytes(members: list[tuple[str | zipfile.ZipInfo, bytes]], compression=zipfile.ZIP_STORED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=compression) as zf:
        for name, data in members:
            zf.writestr(name, data)
    return buffer.getvalue()


def assert_same_outputs(a: torch.nn.Module, b: torch.nn.Module) -> None:
    obs = observation(7)
    actions = torch.rand((2, 5, CONFIG.action_dim), generator=torch.Generator().manual_seed(8)) * 2 - 1
    with torch.no_grad():
        za, zb = a.encode(obs), b.encode(obs)
        assert torch.equal(za, zb)
        assert torch.equal(a.rollout(za, actions), b.rollout(zb, actions))
        assert torch.equal(a.inverse_dynamics(za, za), b.inverse_dynamics(zb, zb))


# --- the pickle payload -------------------------------------------------------------------


class Payload:
    """Unpickling this creates MARKER: the proof that something ran submitted code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return builtins.open, (self.marker, "w")


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "PWNED"
    yield path
    assert not path.exists(), "unpickling happened: the marker file was created"


def payloads(marker: Path) -> dict[str, bytes]:
    """Pickle, PyTorch zip, TorchScript-like zip and numpy object files carrying the payload."""
    result = {f"pickle{protocol}": pickle.dumps(Payload(marker), protocol=protocol) for protocol in range(6)}
    buffer = io.BytesIO()
    torch.save({"weights": Payload(marker)}, buffer)  # a real PyTorch zip checkpoint (data.pkl inside)
    result["torch_save"] = buffer.getvalue()
    result["torchscript"] = zip_bytes([("archive/constants.pkl", result["pickle2"]),
                                       ("archive/code/__torch__/model.py", b"import os\n"),
                                       ("archive/data.pkl", result["pickle2"])])
    result["pt2"] = zip_bytes([("archive/archive_format", b"pt2"), ("archive/models/model.json", b"{}"),
                               ("archive/data/constants/c0.pt", result["pickle4"])])
    buffer = io.BytesIO()
    np.save(buffer, np.array([Payload(marker), 1], dtype=object), allow_pickle=True)
    result["npy_object"] = buffer.getvalue()
    buffer = io.BytesIO()
    np.savez(buffer, weights=np.array([Payload(marker)], dtype=object))
    result["npz_object"] = buffer.getvalue()
    return result


def test_payload_really_runs_code_when_unpickled(tmp_path):
    control = tmp_path / "control"
    for protocol in range(6):
        pickle.loads(pickle.dumps(Payload(control), protocol=protocol))
        assert control.exists()
        control.unlink()


@pytest.mark.parametrize("kind", ["pickle0", "pickle1", "pickle2", "pickle3", "pickle4", "pickle5", "torch_save",
                                  "torchscript", "pt2", "npy_object", "npz_object"])
def test_payload_as_weights_file_is_refused(tmp_path, marker, files, kind):
    folder = write_folder(tmp_path, files[0], payloads(marker)[kind])
    with pytest.raises(UnsafeCheckpoint):
        load_checkpoint(folder)


@pytest.mark.parametrize("kind", ["pickle0", "pickle2", "pickle4", "torch_save", "torchscript", "pt2", "npy_object",
                                  "npz_object"])
@pytest.mark.parametrize("filename", ["model.pt", "model.pth", "model.pkl", "model.ckpt", "model.pt2", "model.bin",
                                      "submission.tar", "submission.zip", "submission"])
def test_payload_as_checkpoint_file_is_refused(tmp_path, marker, kind, filename):
    path = tmp_path / filename
    path.write_bytes(payloads(marker)[kind])
    with pytest.raises(UnsafeCheckpoint):
        load_checkpoint(path)
    with pytest.raises(UnsafeCheckpoint):
        unpack_checkpoint(path, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("member", ["model.safetensors", "model.pt", "model.pkl", "archive/data.pkl", "data.pkl"])
def test_payload_inside_an_archive_is_refused(tmp_path, marker, files, member):
    evil = payloads(marker)["pickle4"]
    members = {"config.json": files[0], "model.safetensors": files[1], member: evil}
    path = tmp_path / "submission.tar"
    path.write_bytes(tar_bytes([(tar_info(name), content) for name, content in members.items()]))
    with pytest.raises(UnsafeCheckpoint):
        load_checkpoint(path)


def test_pickle_named_files_next_to_a_good_checkpoint_are_refused(tmp_path, marker, files):
    folder = write_folder(tmp_path, files[0], files[1], **{"extra.pt": payloads(marker)["torch_save"]})
    with pytest.raises(UnsafeCheckpoint):
        load_checkpoint(folder)


def test_loading_never_touches_pickle(original, monkeypatch):
    _, folder = original

    def forbidden(*args, **kwargs):
        raise AssertionError("a deserialiser that can run code was called")

    for module, name in [(pickle, "load"), (pickle, "loads"), (pickle, "Unpickler"), (torch, "load"),
                         (torch.jit, "load"), (np, "load")]:
        monkeypatch.setattr(module, name, forbidden)
    loaded = load_checkpoint(folder)
    assert loaded.config == CONFIG


# --- round trips --------------------------------------------------------------------------


def test_round_trip_is_identical(original):
    model, folder = original
    assert sorted(p.name for p in folder.parent.iterdir()) == ["good"]  # no temp folder left behind
    rng = torch.get_rng_state()
    loaded = load_checkpoint(folder)
    assert torch.equal(rng, torch.get_rng_state())  # building the model leaves the caller's RNG alone
    assert isinstance(loaded.model, WorldModel) and not loaded.model.training
    assert loaded.config == CONFIG
    assert loaded.task == "insertion_usb" and loaded.metadata["metrics"] == {"success": 0.5}
    for key in ("data", "manifest_sha256", "steps", "seed", "created", "code_version", "git_commit", "torch"):
        assert key in loaded.provenance
    state, restored = model.state_dict(), loaded.model.state_dict()
    assert state.keys() == restored.keys() and all(torch.equal(state[k], restored[k]) for k in state)
    assert any(k.startswith("normaliser.") for k in state)
    assert_same_outputs(model, loaded.model)


def test_archive_round_trip_with_sha256(original, tmp_path):
    model, folder = original
    sha = pack_checkpoint(folder, tmp_path / "a.tar")
    assert sha == pack_checkpoint(folder, tmp_path / "b.tar")  # deterministic bytes
    assert (tmp_path / "a.tar").read_bytes() == (tmp_path / "b.tar").read_bytes()
    assert verify_sha256(tmp_path / "a.tar", sha) == sha
    assert verify_sha256(folder, sha) == sha  # a folder's digest is that of its canonical archive
    loaded = load_checkpoint(tmp_path / "a.tar", expected_sha256=sha.upper())
    assert loaded.sha256 == sha == load_checkpoint(folder).sha256
    assert_same_outputs(model, loaded.model)
    out = unpack_checkpoint(tmp_path / "a.tar", tmp_path / "unpacked", expected_sha256=sha)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors"]
    assert load_checkpoint(out).sha256 == sha
    with pytest.raises(FileExistsError):
        unpack_checkpoint(tmp_path / "a.tar", out)


def test_zip_and_compressed_archives_are_refused_unopened(files, tmp_path, monkeypatch):
    """A checkpoint archive is a plain tar: a zip, even of the two right files, is never parsed."""
    members = [("config.json", files[0]), ("model.safetensors", files[1])]
    (tmp_path / "c.zip").write_bytes(zip_bytes(members))

    def forbidden(*args, **kwargs):
        raise AssertionError("the loader opened a zip archive")

    monkeypatch.setattr(zipfile, "ZipFile", forbidden)
    with pytest.raises(UnsafeCheckpoint, match="zip archive"):
        load_checkpoint(tmp_path / "c.zip")
    with pytest.raises(UnsafeCheckpoint, match="zip archive"):
        unpack_checkpoint(tmp_path / "c.zip", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    (tmp_path / "e.tar.gz").write_bytes(tar_bytes([(tar_info(n), d) for n, d in members], mode="w:gz"))
    with pytest.raises(UnsupportedCheckpoint, match="gzip"):
        load_checkpoint(tmp_path / "e.tar.gz")


def test_tampered_archive_fails_verification(original, tmp_path):
    _, folder = original
    archive = tmp_path / "a.tar"
    sha = pack_checkpoint(folder, archive)
    data = bytearray(archive.read_bytes())
    data[len(data) // 3] ^= 0x01  # one byte inside the weights
    archive.write_bytes(bytes(data))
    with pytest.raises(ChecksumMismatch):
        verify_sha256(archive, sha)
    with pytest.raises(ChecksumMismatch):
        load_checkpoint(archive, expected_sha256=sha)
    with pytest.raises(ChecksumMismatch):
        unpack_checkpoint(archive, tmp_path / "out", expected_sha256=sha)
    assert not (tmp_path / "out").exists()


def test_save_is_atomic_and_refuses_to_clobber(original, tmp_path, monkeypatch):
    model, _ = original
    target = save_checkpoint(model, tmp_path / "ck", PROVENANCE)
    with pytest.raises(FileExistsError):
        save_checkpoint(model, target, PROVENANCE)
    save_checkpoint(model, target, {**PROVENANCE, "steps": 11}, overwrite=True)
    assert load_checkpoint(target).provenance["steps"] == 11

    def broken(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        save_checkpoint(model, tmp_path / "other", PROVENANCE)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]  # neither the target nor a temp folder
    with pytest.raises(ValueError):
        save_checkpoint(model, tmp_path / "x", {"bad": float("nan")})
    with pytest.raises(TypeError):
        save_checkpoint(torch.nn.Linear(2, 2), tmp_path / "y", PROVENANCE)


# --- config.json --------------------------------------------------------------------------


@pytest.mark.parametrize("edit, error", [
    (lambda m: m.update(format="someone-elses-checkpoint"), UnsupportedCheckpoint),
    (lambda m: m.update(format_version=2), UnsupportedCheckpoint),  # a future version
    (lambda m: m.update(format_version="1"), UnsupportedCheckpoint),
    (lambda m: m["model"].update(architecture="resnet50"), UnsupportedCheckpoint),
    (lambda m: m["model"].update(config_version=2), UnsupportedCheckpoint),
    (lambda m: m["model"].update(config_version=True), UnsupportedCheckpoint),
    (lambda m: m["model"].update(latent_dim="16"), MalformedCheckpoint),
    (lambda m: m["model"].update(latent_dim=16.0), MalformedCheckpoint),
    (lambda m: m["model"].update(latent_dim=True), MalformedCheckpoint),
    (lambda m: m["model"].update(latent_dim=10**9), MalformedCheckpoint),
    (lambda m: m["model"].update(pointnet_widths=[8] * 1000), MalformedCheckpoint),
    (lambda m: m["model"].update(dim_match="no"), MalformedCheckpoint),
    (lambda m: m["model"].update(visual="lidar"), MalformedCheckpoint),
    (lambda m: m["model"].update(predictor_layers=2), MalformedCheckpoint),  # valid-looking, unbuildable
    (lambda m: m["model"].update(action_range=[0.2]), MalformedCheckpoint),  # one bound, not one per dimension
    (lambda m: m["model"].update(action_range=[2.0] * 6), MalformedCheckpoint),
    (lambda m: m["model"].update(action_range="all"), MalformedCheckpoint),
    (lambda m: m["model"].update(__import__="os"), MalformedCheckpoint),
    (lambda m: m["model"].pop("visual"), MalformedCheckpoint),
    (lambda m: m["model"].update(latent_dim=32), TensorMismatch),  # the weights are for latent_dim 16
    (lambda m: m["model"].update(latent_dim=65536), CheckpointTooLarge),  # refused on the meta device
    (lambda m: m.update(code="import os"), MalformedCheckpoint),
    (lambda m: m.pop("provenance"), MalformedCheckpoint),
    (lambda m: m.update(provenance="me"), MalformedCheckpoint),
    (lambda m: m.update(task="../../etc"), MalformedCheckpoint),
    (lambda m: m.update(metrics=[1]), MalformedCheckpoint),
    (lambda m: m.update(model=[]), MalformedCheckpoint),
])
def test_bad_manifest_is_refused(tmp_path, files, edit, error):
    folder = write_folder(tmp_path, with_manifest(files, edit), files[1])
    with pytest.raises(error):
        load_checkpoint(folder)


@pytest.mark.parametrize("config", [
    b"{not json", b"", b"[]", b'"text"', b"\xff\xfe{}", b'{"format": NaN}',
    b'{"format": "contactworld-checkpoint", "format": "contactworld-checkpoint"}', b"[" * 100000 + b"]" * 100000,
])
def test_invalid_json_is_refused(tmp_path, files, config):
    folder = write_folder(tmp_path, config, files[1])
    with pytest.raises(CheckpointTooLarge if len(config) > ck.DEFAULT_MAX_CONFIG_BYTES else MalformedCheckpoint):
        load_checkpoint(folder)


def test_oversized_config_is_refused_before_reading(tmp_path, files):
    folder = write_folder(tmp_path, b"", files[1])
    os.truncate(folder / "config.json", 2**40)  # sparse: reading it would take minutes
    with pytest.raises(CheckpointTooLarge, match="config.json"):
        load_checkpoint(folder)
    with pytest.raises(CheckpointTooLarge):
        load_checkpoint(write_folder(tmp_path, files[0], files[1], name="b"), max_config_bytes=100)


# --- model.safetensors --------------------------------------------------------------------


def test_oversized_weights_are_refused_before_reading(tmp_path, files):
    folder = write_folder(tmp_path, files[0], b"")
    os.truncate(folder / "model.safetensors", 2**40)  # 1 TiB sparse file

    def forbidden(*args, **kwargs):
        raise AssertionError("the oversized file was read")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ck.archive.Blob, "read", forbidden)
        patch.setattr(ck.archive.Blob, "read_all", forbidden)
        with pytest.raises(CheckpointTooLarge, match="model.safetensors"):
            load_checkpoint(folder)
    with pytest.raises(CheckpointTooLarge):
        load_checkpoint(write_folder(tmp_path, files[0], files[1], name="b"), max_bytes=len(files[1]) - 1)
    archive = tmp_path / "big.tar"
    archive.write_bytes(b"")
    os.truncate(archive, 2**40)
    with pytest.raises(CheckpointTooLarge):
        load_checkpoint(archive)


def test_huge_declared_header_is_refused_before_reading(tmp_path, files):
    for length, error in [(2**60, CheckpointTooLarge), (ck.DEFAULT_MAX_HEADER_BYTES + 8, CheckpointTooLarge),
                          (2**16, MalformedCheckpoint)]:  # within the limit but past the end of the file
        weights = struct.pack("<Q", length) + b'{"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}}'
        folder = write_folder(tmp_path, files[0], weights, name=f"h{length}")
        with pytest.raises(error):
            load_checkpoint(folder)
    with pytest.raises(CheckpointTooLarge):
        load_checkpoint(write_folder(tmp_path, files[0], files[1], name="small"), max_header_bytes=64)


def _first(header: dict) -> str:
    return min(name for name in header if name != "__metadata__")


def _set(header, name, key, value):
    header[name][key] = value


HEADER_TRICKS = {
    "metadata_nested": (lambda h, n: h.update(__metadata__={"format": {"pickle": "x"}}), MalformedCheckpoint),
    "metadata_list": (lambda h, n: h.update(__metadata__=["x"]), MalformedCheckpoint),
    "special_key": (lambda h, n: h.update(__code__={"dtype": "F32", "shape": [0], "data_offsets": [0, 0]}),
                    MalformedCheckpoint),
    "extra_field": (lambda h, n: _set(h, n, "loader", "pickle"), MalformedCheckpoint),
    "entry_not_object": (lambda h, n: h.update({n: "x"}), MalformedCheckpoint),
    "unknown_dtype": (lambda h, n: _set(h, n, "dtype", "C64"), MalformedCheckpoint),
    "object_dtype": (lambda h, n: _set(h, n, "dtype", "O"), MalformedCheckpoint),
    "shape_bool": (lambda h, n: _set(h, n, "shape", [True]), MalformedCheckpoint),
    "shape_negative": (lambda h, n: _set(h, n, "shape", [-1]), MalformedCheckpoint),
    "shape_huge": (lambda h, n: _set(h, n, "shape", [2**40, 2**40]), MalformedCheckpoint),
    "offsets_reversed": (lambda h, n: _set(h, n, "data_offsets", h[n]["data_offsets"][::-1]), MalformedCheckpoint),
    "offsets_out_of_file": (lambda h, n: _set(h, n, "data_offsets", [10**12, 10**12 + 4 * np.prod(h[n]["shape"],
                                                                                                   dtype=int).item()]),
                            MalformedCheckpoint),
    "offsets_float": (lambda h, n: _set(h, n, "data_offsets", [0.0, 4.0]), MalformedCheckpoint),
}


@pytest.mark.parametrize("trick", sorted(HEADER_TRICKS))
def test_safetensors_header_tricks_are_refused(tmp_path, files, trick):
    edit, error = HEADER_TRICKS[trick]
    header, body = split_safetensors(files[1])
    edit(header, _first(header))
    with pytest.raises(error):
        load_checkpoint(write_folder(tmp_path, files[0], join_safetensors(header, body)))


def test_overlapping_or_gapped_tensors_are_refused(tmp_path, files):
    header, body = split_safetensors(files[1])
    entries = sorted((n for n in header if n != "__metadata__"), key=lambda n: header[n]["data_offsets"][0])
    b = entries[1]
    size_b = header[b]["data_offsets"][1] - header[b]["data_offsets"][0]
    shared = json.loads(json.dumps(header))
    shared[b]["data_offsets"] = [0, size_b]  # b aliases a's bytes
    for i, (h, data) in enumerate([(shared, body), (header, body + b"\x00" * 4)]):  # aliasing; trailing bytes
        with pytest.raises(MalformedCheckpoint):
            load_checkpoint(write_folder(tmp_path, files[0], join_safetensors(h, data), name=f"o{i}"))
    truncated = files[1][:-4]
    with pytest.raises(MalformedCheckpoint):
        load_checkpoint(write_folder(tmp_path, files[0], truncated, name="t"))


def _tensors(files) -> dict[str, torch.Tensor]:
    from safetensors.torch import load

    return dict(sorted(load(files[1]).items()))  # safetensors returns its own order


def _save(tensors) -> bytes:
    from safetensors.torch import save

    return save(tensors)


def test_missing_extra_reshaped_or_retyped_tensors_are_refused(tmp_path, files):
    tensors = _tensors(files)
    name = next(n for n in tensors if n.endswith("weight") and tensors[n].ndim == 2)
    variants = {
        "missing": {k: v for k, v in tensors.items() if k != name},
        "extra": {**tensors, "backdoor.weight": torch.zeros(3)},
        "reshaped": {**tensors, name: tensors[name].flatten()},
        "bigger": {**tensors, name: torch.zeros(tensors[name].shape[0] + 1, *tensors[name].shape[1:])},
        "float64": {**tensors, name: tensors[name].double()},
        "int": {**tensors, name: tensors[name].to(torch.int32)},
    }
    for label, variant in variants.items():
        with pytest.raises(TensorMismatch):
            load_checkpoint(write_folder(tmp_path, files[0], _save(variant), name=label))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_weights_and_buffers_are_refused(tmp_path, files, value):
    tensors = _tensors(files)
    weight = next(n for n in tensors if n.endswith("weight"))
    for name in (weight, next(n for n in tensors if n.startswith("normaliser.std"))):
        bad = {**tensors, name: tensors[name].clone()}
        bad[name].view(-1)[0] = value
        with pytest.raises(NonFiniteWeights):
            load_checkpoint(write_folder(tmp_path, files[0], _save(bad), name=name))


@pytest.mark.parametrize("weights, error", [
    (b"", MalformedCheckpoint), (b"\x00" * 9, MalformedCheckpoint), (b"hello world, not weights", MalformedCheckpoint),
    ("numpy_float", UnsupportedCheckpoint),
])
def test_other_non_safetensors_weights_are_refused(tmp_path, files, weights, error):
    if weights == "numpy_float":
        buffer = io.BytesIO()
        np.save(buffer, np.zeros(4, dtype=np.float32))
        weights = buffer.getvalue()
    with pytest.raises(error):
        load_checkpoint(write_folder(tmp_path, files[0], weights))


# --- the container ------------------------------------------------------------------------


def test_folder_layout_is_strict(tmp_path, files):
    with pytest.raises(MalformedCheckpoint, match="lacks"):
        folder = tmp_path / "no_config"
        folder.mkdir()
        (folder / "model.safetensors").write_bytes(files[1])
        load_checkpoint(folder)
    with pytest.raises(MalformedCheckpoint, match="unexpected"):
        load_checkpoint(write_folder(tmp_path, files[0], files[1], name="extra", **{"README.md": b"hi"}))
    linked = write_folder(tmp_path, files[0], files[1], name="linked")
    (linked / "model.safetensors").unlink()
    (linked / "model.safetensors").symlink_to(tmp_path / "extra" / "model.safetensors")
    with pytest.raises(UnsafeCheckpoint, match="link"):
        load_checkpoint(linked)
    fifo = write_folder(tmp_path, files[0], files[1], name="fifo")
    (fifo / "model.safetensors").unlink()
    os.mkfifo(fifo / "model.safetensors")  # opening must not block
    with pytest.raises(UnsafeCheckpoint, match="regular"):
        load_checkpoint(fifo)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nothing")


def test_bare_or_unknown_files_are_unsupported(tmp_path, files):
    (tmp_path / "model.safetensors").write_bytes(files[1])
    with pytest.raises(UnsupportedCheckpoint, match="bare safetensors"):
        load_checkpoint(tmp_path / "model.safetensors")
    (tmp_path / "random.dat").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(UnsupportedCheckpoint):
        load_checkpoint(tmp_path / "random.dat")


def _good_members(files):
    return [(tar_info("config.json"), files[0]), (tar_info("model.safetensors"), files[1])]


def _device(name):
    info = tar_info(name, tarfile.CHRTYPE)
    info.devmajor, info.devminor = 1, 3
    return info


TAR_TRICKS = {
    "absolute": (lambda f: [(tar_info("/config.json"), f[0]), (tar_info("model.safetensors"), f[1])], UnsafeCheckpoint),
    "dotdot": (lambda f: [(tar_info("config.json"), f[0]), (tar_info("../model.safetensors"), f[1])], UnsafeCheckpoint),
    "nested_dotdot": (lambda f: _good_members(f) + [(tar_info("a/../../x"), b"x")], UnsafeCheckpoint),
    "symlink": (lambda f: [(tar_info("config.json", tarfile.SYMTYPE, "/etc/passwd"), b""),
                           (tar_info("model.safetensors"), f[1])], UnsafeCheckpoint),
    "hardlink": (lambda f: [(tar_info("model.safetensors"), f[1]),
                            (tar_info("config.json", tarfile.LNKTYPE, "/etc/passwd"), b"")], UnsafeCheckpoint),
    "device": (lambda f: _good_members(f) + [(_device("config.json"), b"")], UnsafeCheckpoint),
    "fifo": (lambda f: [(tar_info("config.json", tarfile.FIFOTYPE), b""), (tar_info("model.safetensors"), f[1])],
             UnsafeCheckpoint),
    "duplicate": (lambda f: _good_members(f) + [(tar_info("config.json"), b"{}")], UnsafeCheckpoint),
    "extra": (lambda f: _good_members(f) + [(tar_info("README.md"), b"hi")], MalformedCheckpoint),
    "directory": (lambda f: [(tar_info("ckpt", tarfile.DIRTYPE), b"")] + _good_members(f), MalformedCheckpoint),
    "prefixed": (lambda f: [(tar_info("ckpt/config.json"), f[0]), (tar_info("ckpt/model.safetensors"), f[1])],
                 MalformedCheckpoint),
    "missing": (lambda f: _good_members(f)[:1], MalformedCheckpoint),
}


@pytest.mark.parametrize("trick", sorted(TAR_TRICKS))
def test_tar_tricks_are_refused(tmp_path, files, trick):
    build, error = TAR_TRICKS[trick]
    archive = tmp_path / "evil.tar"
    archive.write_bytes(tar_bytes(build(files)))
    with pytest.raises(error):
        load_checkpoint(archive)
    with pytest.raises(error):
        unpack_checkpoint(archive, tmp_path / "sub" / "out")
    assert not (tmp_path / "sub").exists() and not (tmp_path / "model.safetensors").exists()


def test_tar_with_trailing_data_or_oversized_member_is_refused(tmp_path, files):
    archive = tmp_path / "a.tar"
    archive.write_bytes(tar_bytes(_good_members(files)) + b"PK\x05\x06" + b"\x00" * 18)  # a zip tail: polyglot
    with pytest.raises(MalformedCheckpoint, match="after the end"):
        load_checkpoint(archive)
    archive.write_bytes(tar_bytes([(tar_info("config.json"), b" " * 70000), (tar_info("model.safetensors"), files[1])]))
    with pytest.raises(CheckpointTooLarge, match="config.json"):
        load_checkpoint(archive)


def test_errors_are_one_family():
    for error in (UnsupportedCheckpoint, MalformedCheckpoint, TensorMismatch, NonFiniteWeights, UnsafeCheckpoint,
                  CheckpointTooLarge, ChecksumMismatch):
        assert issubclass(error, CheckpointError) and issubclass(error, ValueError)
    assert issubclass(TensorMismatch, MalformedCheckpoint) and issubclass(NonFiniteWeights, MalformedCheckpoint)
    with pytest.raises(ValueError):
        verify_sha256(__file__, "not-a-digest")


def test_random_corruption_only_raises_checkpoint_errors(original, files, tmp_path):
    """Seeded byte flips, cuts and insertions in the headers: a typed refusal or a clean load, nothing else."""
    _, folder = original
    archive = tmp_path / "a.tar"
    pack_checkpoint(folder, archive)
    sources = {"tar": archive.read_bytes(), "config": files[0], "weights": files[1]}
    header_end = 8 + struct.unpack("<Q", files[1][:8])[0]
    rng = random.Random(0)
    for case in range(60):
        target = ("tar", "config", "weights")[case % 3]
        data = bytearray(sources[target])
        end = {"tar": 1536, "config": len(data), "weights": header_end}[target]
        for _ in range(rng.choice((1, 2, 8))):
            position = rng.randrange(min(end, len(data)))
            if rng.random() < 0.7:
                data[position] = rng.randrange(256)
            else:
                del data[position:position + rng.randrange(1, 9)]
        if target == "tar":
            path = tmp_path / f"case{case}.tar"
            path.write_bytes(bytes(data))
        else:
            config, weights = (bytes(data), files[1]) if target == "config" else (files[0], bytes(data))
            path = write_folder(tmp_path, config, weights, name=f"case{case}")
        try:
            load_checkpoint(path)
        except CheckpointError:
            pass
