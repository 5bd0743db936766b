"""`cw-server collect`: resume after a stop, a crash or a SIGKILL, mismatches, skips, the CLI."""
from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cw_client.shared.modalities import ALL_MODALITIES, tactile_force_field_key
from cw_server.cli.main import main
from cw_server.data.collector import CollectConfig, collect, parse_modalities
from cw_server.data.dataset import DatasetError, DatasetWriter, dataset_specs, load_dataset, read_manifest

TASK = "insertion_usb"
FORCE = tactile_force_field_key("right")
REPO = Path(__file__).resolve().parents[2]


def _collect(path, episodes, **kwargs):
    return collect(CollectConfig(TASK, path, episodes=episodes, **kwargs), stream=None)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Two episodes collected in one uninterrupted run (state and action only)."""
    path = tmp_path_factory.mktemp("reference") / "demos"
    _collect(path, 2)
    return path


def _assert_consistent(path):
    dataset = load_dataset(path)
    manifest = read_manifest(path)
    np.testing.assert_array_equal(dataset.episode_ends, np.cumsum(manifest["episode_lengths"]))
    for key, array in dataset.data.items():
        assert array.shape[0] == dataset.num_frames, key  # nothing past the last committed end
    assert len(manifest["episode_seeds"]) == len(set(manifest["episode_seeds"])) == len(dataset)
    tried = sorted(manifest["episode_seeds"] + manifest["skipped_seeds"])
    assert tried == list(range(len(tried)))
    return dataset


def _assert_same_episodes(path, reference):
    dataset, expected = _assert_consistent(path), load_dataset(reference)
    assert dataset.seeds == expected.seeds
    np.testing.assert_array_equal(dataset.episode_ends, expected.episode_ends)
    for index in range(len(expected)):
        for key, values in expected.episode(index).items():
            np.testing.assert_array_equal(dataset.episode(index)[key], values, err_msg=f"episode {index} {key}")


def test_resume_appends_the_next_episode_and_keeps_the_first(tmp_path, reference):
    path = tmp_path / "demos"
    assert _collect(path, 1).episodes == 1
    first = {key: values.tobytes() for key, values in load_dataset(path).episode(0).items()}
    result = _collect(path, 2)
    assert (result.episodes, result.new_episodes) == (2, 1)
    assert {k: v.tobytes() for k, v in load_dataset(path).episode(0).items()} == first
    _assert_same_episodes(path, reference)
    assert len(read_manifest(path)["sessions"]) == 2
    again = _collect(path, 2)  # already complete: nothing to do, nothing changes
    assert (again.episodes, again.new_episodes, again.steps) == (2, 0, 0)
    _assert_same_episodes(path, reference)


def test_a_crash_after_the_end_or_after_frames_loses_only_that_episode(tmp_path, reference):
    path = tmp_path / "demos"
    _collect(path, 1)
    committed = load_dataset(path).num_frames
    state_dim = load_dataset(path).data["state"].shape[1]
    writer = DatasetWriter(path, dataset_specs(6, state_dim))
    garbage = {"action": np.full((7, 6), 0.5, np.float32), "state": np.full((7, state_dim), 9.0)}
    writer.append_episode(garbage)  # crash 1: frames and end written, manifest not rewritten
    assert len(load_dataset(path)) == 1  # the reader does not count it
    writer.append_frames(garbage)  # crash 2: frames appended, episode_ends not updated
    assert writer.frames("state") == committed + 14 and writer.num_episodes == 2
    _collect(path, 2)
    _assert_same_episodes(path, reference)


def test_sigkill_mid_collection_then_resume(tmp_path, reference):
    path = tmp_path / "demos"
    command = [sys.executable, "-m", "cw_server.cli.main", "collect", "--task", TASK, "--episodes", "4",
               "--out", str(path), "--quiet"]
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while True:
            manifest = read_manifest(path) if (path / "manifest.json").exists() else None
            if manifest and manifest["episode_seeds"]:
                break
            assert process.poll() is None, "collect ended before its first episode was committed"
            assert time.monotonic() < deadline
            time.sleep(0.005)
        assert process.poll() is None  # a real kill of a running collector
        process.send_signal(signal.SIGKILL)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == -signal.SIGKILL
    _assert_consistent(path)  # the reader sees only committed episodes
    _collect(path, 2)  # resume (to 2: the killed run may have committed the second already)
    _assert_same_episodes(path, reference)


def test_resuming_with_other_settings_fails_clearly_and_changes_nothing(tmp_path, reference, capsys):
    path = tmp_path / "demos"
    shutil.copytree(reference, path)
    with pytest.raises(DatasetError,
                       match=r"modalities: dataset has \[\], command asks for \['tactile_force_field_right'\]"):
        _collect(path, 3, modalities=(FORCE,))
    with pytest.raises(DatasetError, match="noise"):
        _collect(path, 3, noise=0.2)
    with pytest.raises(DatasetError, match="partition: dataset has 'train', command asks for 'heldout'"):
        _collect(path, 3, partition="heldout")
    assert main(["collect", "--task", TASK, "--episodes", "3", "--out", str(path), "--max-steps", "20"]) == 2
    assert "max_steps" in capsys.readouterr().err
    _assert_same_episodes(path, reference)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("not a dataset")
    with pytest.raises(DatasetError, match="no manifest.json"):
        _collect(tmp_path / "other", 1)


def test_seeds_the_expert_does_not_complete_within_the_cap_are_skipped(tmp_path, reference):
    expected = load_dataset(reference)
    lengths, seeds = list(expected.episode_lengths), expected.seeds
    cap = int(min(lengths))
    first_fit = seeds[lengths.index(cap)]
    result = _collect(tmp_path / "demos", 1, max_steps=cap)
    manifest = read_manifest(tmp_path / "demos")
    assert manifest["episode_seeds"] == [first_fit] and manifest["episode_lengths"] == [cap]
    assert manifest["skipped_seeds"] == list(range(first_fit)) and result.skipped == first_fit
    assert manifest["max_steps"] == cap
    np.testing.assert_array_equal(load_dataset(tmp_path / "demos").episode(0)["state"],
                                  expected.episode(seeds.index(first_fit))["state"])


def test_cli_collects_end_to_end_with_progress_and_speed(tmp_path, capsys):
    path = tmp_path / "demos"
    assert main(["collect", "--task", TASK, "--episodes", "1", "--modalities", FORCE, "--out", str(path)]) == 0
    captured = capsys.readouterr()
    assert "steps/s" in captured.out and "1 episodes" in captured.out
    assert "1/1 episodes" in captured.err and "ETA" in captured.err
    dataset = load_dataset(path)
    assert set(dataset.keys) == {"action", "state", FORCE} and len(dataset) == 1
    assert dataset.manifest["collection"]["steps_per_second"] > 0
    assert main(["collect", "--task", TASK, "--modalities", "wrist,bogus", "--out", str(tmp_path / "x")]) == 2
    assert "unknown modalities" in capsys.readouterr().err
    assert main(["collect", "--task", "no_such_task", "--out", str(tmp_path / "y")]) == 2
    assert "unknown task" in capsys.readouterr().err


def test_modalities_argument():
    assert parse_modalities("") == () and parse_modalities(None) == ()
    assert parse_modalities("all") == ALL_MODALITIES
    assert parse_modalities(f"pointcloud, {FORCE}") == ("pointcloud", FORCE)
    with pytest.raises(ValueError, match="duplicate"):
        parse_modalities("wrist,wrist")
