"""The shipped held-out pairs: hashes, protocol invariants, replay, and reproducible generation."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from cw_server import make_env, success
from cw_server.data.pairs import (BUDGETS, OFFSETS, PAIRS_PER_OFFSET, BenchmarkIntegrityError, MANIFEST_PATH,
                                  load_pairs, pair_path, play_pair, read_manifest)
from cw_server.data.rollout import run_expert_episode
from cw_server.data.splits import HELDOUT_SEED_BASE
from cw_server.sim.state import SimState

SHIPPED = sorted(read_manifest()["tasks"])


def test_every_registered_task_ships_pairs():
    from cw_server.tasks.registry import TASKS

    assert SHIPPED == sorted(TASKS)


@pytest.mark.parametrize("task_id", SHIPPED)
def test_pairs_match_their_hash_and_the_protocol(task_id):
    pairs = load_pairs(task_id)
    offsets = pairs.arrays["offset"]
    for offset in OFFSETS:
        assert (offsets == offset).sum() == PAIRS_PER_OFFSET, offset
    np.testing.assert_array_equal(pairs.arrays["budget"], [BUDGETS[int(o)] for o in offsets])
    assert (pairs.arrays["episode_seed"] >= HELDOUT_SEED_BASE).all(), "pairs come from held-out seeds only"
    env = make_env(task_id)
    try:
        like = env.get_state()
        for pair in pairs:
            initial = SimState.from_vector(pair.initial_state, like=like)
            assert not success(initial, pair.goal), f"pair {pair.index} is solved at step 0"
            assert np.isfinite(pair.actions).all() and pair.actions.shape == (pair.offset, env.task.spec.action_dim)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", SHIPPED)
def test_a_few_pairs_replay_to_success(task_id):
    pairs = load_pairs(task_id)
    env = make_env(task_id)
    try:
        for pair in pairs.with_offset(12)[:2]:
            solved, _ = play_pair(env, pair, lambda t: pair.actions[min(t, pair.offset - 1)], steps=pair.offset)
            assert solved, f"pair {pair.index}"
    finally:
        env.close()


def test_a_changed_pair_file_is_refused(tmp_path):
    task_id = SHIPPED[0]
    shutil.copy(MANIFEST_PATH, tmp_path / MANIFEST_PATH.name)
    with np.load(pair_path(task_id)) as data:
        arrays = {name: data[name] for name in data.files}
    arrays["goal_object_pose"][0, 0] += 1e-6
    np.savez_compressed(pair_path(task_id, tmp_path), **arrays)
    with pytest.raises(BenchmarkIntegrityError, match="content hash"):
        load_pairs(task_id, tmp_path)


@pytest.mark.parametrize("task_id", SHIPPED)
def test_the_first_heldout_episode_regenerates_the_shipped_states_bit_for_bit(task_id):
    pairs = load_pairs(task_id)
    manifest = read_manifest()["tasks"][task_id]
    seed = manifest["heldout_seeds"][0]
    env = make_env(task_id)
    try:
        episode = run_expert_episode(env, seed, read_manifest()["expert_noise"], env.task.spec.max_episode_steps)
    finally:
        env.close()
    rows = np.flatnonzero(pairs.arrays["episode_seed"] == seed)
    assert len(rows) > 0
    for row in rows:
        start, offset = pairs.arrays["start"][row], pairs.arrays["offset"][row]
        np.testing.assert_array_equal(pairs.arrays["initial_state"][row], episode.states[start].to_vector())
        np.testing.assert_array_equal(pairs.arrays["goal_state"][row], episode.states[start + offset].to_vector())
        np.testing.assert_array_equal(pairs.arrays["actions"][row, :offset], np.stack(episode.actions[start:start + offset]))


def test_goal_observations_are_rendered_from_the_goal_state():
    from cw_client.modalities import POINTCLOUD, tactile_force_field_key
    from cw_server.data.pairs import goal_observation

    pair = load_pairs("insertion_usb").with_offset(48)[0]
    env = make_env("insertion_usb", modalities=(POINTCLOUD, tactile_force_field_key("right")))
    try:
        goal = goal_observation(env, pair)
        np.testing.assert_allclose(env.world.object_pose(), pair.goal_object_pose, atol=1e-9)
        assert goal[POINTCLOUD].shape == (1024, 6)
        start, _ = env.reset(options={"state": SimState.from_vector(pair.initial_state, like=env.get_state())})
        assert np.abs(goal[POINTCLOUD] - start[POINTCLOUD]).max() > 0.005, "goal and start look different"
    finally:
        env.close()
