"""The zarr dataset layout, its truncation rule and reader; a real collection read back."""
from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest
import zarr

from cw_client.shared.modalities import MODALITY_SPECS, POINTCLOUD, WRIST, tactile_force_field_key
from cw_server import make_env
from cw_server.data.collector import CollectConfig, collect, write_manifest
from cw_server.data.dataset import (
    TARGET_CHUNK_BYTES,
    ArraySpec,
    DatasetError,
    DatasetWriter,
    chunk_frames,
    dataset_specs,
    load_dataset,
)
from cw_server.sim.state import SimState

TASK = "insertion_usb"
FORCE = tactile_force_field_key("right")
SPECS = dataset_specs(6, 5, (FORCE, WRIST))


def _frames(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    out = {}
    for key, spec in SPECS.items():
        if spec.dtype == np.uint8:
            out[key] = rng.integers(0, 256, size=(n, *spec.shape), dtype=np.uint8)
        else:
            out[key] = rng.standard_normal((n, *spec.shape)).astype(spec.dtype)
    return out


def _assert_episode(dataset, index, frames):
    episode = dataset.episode(index)
    assert set(episode) == set(frames)
    for key, values in frames.items():
        assert episode[key].dtype == values.dtype
        np.testing.assert_array_equal(episode[key], values)


def test_writer_round_trip_in_the_replay_buffer_layout(tmp_path):
    rng = np.random.default_rng(0)
    first, second = _frames(rng, 3), _frames(rng, 6)
    writer = DatasetWriter(tmp_path, SPECS)
    assert writer.append_episode(first) == 3
    assert writer.append_episode(second) == 9
    dataset = load_dataset(tmp_path)
    assert dataset.keys == tuple(sorted(SPECS))
    np.testing.assert_array_equal(dataset.episode_ends, [3, 9])
    assert dataset.episode_ends.dtype == np.int64 and len(dataset) == 2 and dataset.num_frames == 9
    _assert_episode(dataset, 0, first)
    _assert_episode(dataset, -1, second)
    # zarr format 2 on disk, Blosc zstd, images chunked a few frames at a time
    wrist = json.loads((tmp_path / "data" / WRIST / ".zarray").read_text())
    assert wrist["zarr_format"] == 2 and wrist["compressor"]["id"] == "blosc" and wrist["compressor"]["cname"] == "zstd"
    assert 1 <= wrist["chunks"][0] <= 8 and wrist["chunks"][1:] == [256, 256, 3]
    ends = json.loads((tmp_path / "meta" / "episode_ends" / ".zarray").read_text())
    assert ends["dtype"] == "<i8" and ends["shape"] == [2]
    root = zarr.open_group(str(tmp_path), mode="r", zarr_format=2)
    assert root["data"]["action"].dtype == np.float32 and root["data"]["state"].dtype == np.float64


def test_chunks_hold_about_a_mebibyte():
    for key in ("action", "state", *MODALITY_SPECS):
        spec = SPECS.get(key) or dataset_specs(6, 94, (key,))[key]
        frames = chunk_frames(spec)
        assert 1 <= frames <= 1024 and (frames == 1 or frames * spec.frame_bytes <= TARGET_CHUNK_BYTES), key
    assert chunk_frames(ArraySpec((6,), np.dtype(np.float32))) == 1024
    assert chunk_frames(dataset_specs(6, 94, (WRIST,))[WRIST]) == 4


def test_truncate_drops_frames_appended_after_the_last_end(tmp_path):
    rng = np.random.default_rng(1)
    committed = _frames(rng, 4)
    writer = DatasetWriter(tmp_path, SPECS)
    writer.append_episode(committed)
    writer.append_frames(_frames(rng, 5))  # a crash here: frames written, no end
    reopened = DatasetWriter(tmp_path, SPECS)
    assert reopened.frames("action") == 9
    assert reopened.truncate() == 4
    assert all(reopened.frames(key) == 4 for key in SPECS)
    _assert_episode(load_dataset(tmp_path), 0, committed)
    later = _frames(rng, 2)  # appending after a truncation overwrites the stale chunk tails
    reopened.append_episode(later)
    dataset = load_dataset(tmp_path)
    _assert_episode(dataset, 0, committed)
    _assert_episode(dataset, 1, later)


def test_truncate_to_the_manifest_count_drops_an_unrecorded_end(tmp_path):
    rng = np.random.default_rng(2)
    writer = DatasetWriter(tmp_path, SPECS)
    kept = _frames(rng, 3)
    writer.append_episode(kept)
    writer.append_episode(_frames(rng, 2))  # a crash here: end written, manifest not
    write_manifest(tmp_path, {"episode_seeds": [0], "episode_lengths": [3]})
    assert len(load_dataset(tmp_path)) == 1  # the reader only believes the manifest
    assert writer.truncate(1) == 3
    np.testing.assert_array_equal(writer.episode_ends, [3])
    assert all(writer.frames(key) == 3 for key in SPECS)
    with pytest.raises(DatasetError, match="manifest records 2 episodes"):
        writer.truncate(2)


def test_reopening_with_other_arrays_or_feeding_wrong_frames_fails_clearly(tmp_path):
    writer = DatasetWriter(tmp_path, SPECS)
    with pytest.raises(DatasetError, match="data/action"):
        DatasetWriter(tmp_path, dataset_specs(7, 5, (FORCE, WRIST)))
    with pytest.raises(DatasetError, match="does not record"):
        DatasetWriter(tmp_path, dataset_specs(6, 5, (FORCE,)))
    frames = _frames(np.random.default_rng(3), 2)
    with pytest.raises(ValueError, match="missing"):
        writer.append_frames({k: v for k, v in frames.items() if k != WRIST})
    with pytest.raises(ValueError, match="same number of frames"):
        writer.append_frames({**frames, "action": frames["action"][:1]})
    with pytest.raises(ValueError, match="expected"):
        writer.append_frames({**frames, FORCE: np.zeros((2, 3, 3), np.float32)})
    assert all(writer.frames(key) == 0 for key in SPECS)


# --- a real collection, read back -------------------------------------------------------

MODALITIES = (POINTCLOUD, FORCE)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    path = tmp_path_factory.mktemp("usb") / "demos"
    result = collect(CollectConfig(TASK, path, episodes=2, modalities=MODALITIES), stream=None)
    assert result.episodes == 2 and result.new_episodes == 2
    return path


def test_collected_dataset_has_the_documented_keys_shapes_and_manifest(collected):
    dataset = load_dataset(collected)
    manifest = dataset.manifest
    assert set(dataset.keys) == {"action", "state", *MODALITIES}
    state_dim = sum(size for _, size in manifest["state_fields"])
    assert [name for name, _ in manifest["state_fields"]] == [f.name for f in fields(SimState)]
    for index in range(len(dataset)):
        episode = dataset.episode(index)
        length = manifest["episode_lengths"][index]
        assert episode["action"].shape == (length, 6) and episode["action"].dtype == np.float32
        assert episode["state"].shape == (length, state_dim) and episode["state"].dtype == np.float64
        for key in MODALITIES:
            assert episode[key].shape == (length, *MODALITY_SPECS[key].shape)
            assert episode[key].dtype == MODALITY_SPECS[key].dtype
        assert np.abs(episode["action"]).max() <= 1.0
    ends = dataset.episode_ends
    assert np.all(np.diff(ends) > 0) and ends[0] > 0
    np.testing.assert_array_equal(ends, np.cumsum(manifest["episode_lengths"]))
    assert manifest["num_frames"] == ends[-1]
    assert (manifest["task"], manifest["split"], manifest["modalities"], manifest["noise"]) == \
        (TASK, "train", list(MODALITIES), 0.1)
    tried = sorted(manifest["episode_seeds"] + manifest["skipped_seeds"])
    assert tried == list(range(len(tried))) and manifest["episode_seeds"] == sorted(manifest["episode_seeds"])
    assert {"python", "numpy", "pybullet", "zarr", "torch", "contactworld_pybullet", "git_commit"} <= \
        set(manifest["software"])
    assert manifest["software"]["numpy"] == np.__version__
    assert "benchmark_version" in manifest and manifest["created"] <= manifest["updated"]
    assert manifest["collection"]["steps_per_second"] > 0
    assert manifest["collection"]["simulated_steps"] >= ends[-1]


def test_frame_zero_state_restores_the_episode_start(collected):
    dataset = load_dataset(collected)
    env = make_env(TASK, modalities=MODALITIES)
    try:
        like = env.get_state()
        for index, seed in enumerate(dataset.seeds):
            episode = dataset.episode(index)
            state = SimState.from_vector(episode["state"][0], like)
            obs, info = env.reset(options={"state": state})
            np.testing.assert_allclose(info["object_pose"], state.object_pose, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(obs[POINTCLOUD], episode[POINTCLOUD][0])
            # the state is the seeded start of that episode
            env.reset(seed=seed)
            np.testing.assert_array_equal(env.get_state().to_vector(), episode["state"][0])
    finally:
        env.close()


def test_stored_actions_replayed_from_the_seed_reproduce_the_recording(collected):
    dataset = load_dataset(collected)
    episode = dataset.episode(0)
    env = make_env(TASK, modalities=(FORCE,))  # which observations are rendered must not change the physics
    try:
        obs, _ = env.reset(seed=dataset.seeds[0])
        for t, action in enumerate(episode["action"]):
            np.testing.assert_array_equal(env.get_state().to_vector(), episode["state"][t], err_msg=f"frame {t}")
            np.testing.assert_array_equal(obs[FORCE], episode[FORCE][t], err_msg=f"frame {t}")
            assert not env.scene.completed(env.world)
            obs, *_ = env.step(action)
        assert env.scene.completed(env.world)  # an episode ends where the expert completed
    finally:
        env.close()


def test_any_frame_rerenders_exactly_from_its_stored_state(tmp_path):
    from cw_server.data.collector import CollectConfig, collect

    collect(CollectConfig(task=TASK, out=tmp_path / "d.zarr", episodes=1, modalities=(POINTCLOUD, FORCE),
                          progress=False), stream=None)
    episode = load_dataset(tmp_path / "d.zarr").episode(0)
    env = make_env(TASK, modalities=(POINTCLOUD, FORCE))
    try:
        like = env.get_state()
        for frame in (0, len(episode["state"]) // 2, len(episode["state"]) - 1):
            obs, _ = env.reset(options={"state": SimState.from_vector(episode["state"][frame], like=like)})
            for key in (POINTCLOUD, FORCE):
                np.testing.assert_array_equal(obs[key], episode[key][frame], err_msg=f"{key} frame {frame}")
    finally:
        env.close()
