"""The held-out pairs: hashes, protocol invariants, exact replay, and reproducible generation."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cw_server import make_env, success
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pair_builder import CONTACT_PAIRS_PER_OFFSET, build_pairs
from cw_server.data.pairs import (
    BENCHMARK_MAJOR,
    BUDGETS,
    CONTACT_SLICE,
    MANIFEST_PATH,
    OFFSETS,
    PAIR_SLICES,
    PAIRS_PER_OFFSET,
    PAPER_SLICE,
    BenchmarkIntegrityError,
    load_pairs,
    pair_path,
    read_manifest,
    write_benchmark,
)
from cw_server.data.partitions import HELDOUT_SEED_BASE
from cw_server.eval.play import play_pair, replay_actions
from cw_server.sim.state import SimState

SHIPPED = sorted(read_manifest()["tasks"])


def test_every_registered_task_ships_pairs():
    from cw_server.tasks.registry import TASKS

    assert SHIPPED == sorted(TASKS)


@pytest.mark.parametrize("task_id", SHIPPED)
def test_pairs_match_their_hash_and_the_protocol(task_id):
    """The paper slice: 100 pairs per offset, one per held-out episode; the contact slice:
    at most 50 more per offset, every one labelled contact, each a window of an episode the
    paper slice also draws from and never a window the paper slice already holds."""
    pairs = load_pairs(task_id)
    a = pairs.arrays
    offsets, seeds, starts = a["offset"], a["episode_seed"], a["start"]
    paper = a["pair_slice"] == PAIR_SLICES.index(PAPER_SLICE)
    contact_slice = a["pair_slice"] == PAIR_SLICES.index(CONTACT_SLICE)
    assert np.all(paper | contact_slice) and a["contact"][contact_slice].all()
    entry = read_manifest()["tasks"][task_id]
    for offset in OFFSETS:
        assert (paper & (offsets == offset)).sum() == PAIRS_PER_OFFSET, offset
        in_slice = contact_slice & (offsets == offset)
        assert in_slice.sum() == entry["contact_slice"]["pairs_per_offset"][str(offset)] <= CONTACT_PAIRS_PER_OFFSET
        paper_seeds = seeds[paper & (offsets == offset)]
        assert len(np.unique(paper_seeds)) == len(paper_seeds), f"offset {offset}: one paper pair per held-out episode"
        assert set(seeds[in_slice]) <= set(seeds[paper]), "the contact slice draws from the same held-out episodes"
        windows = list(zip(seeds[offsets == offset], starts[offsets == offset], strict=True))
        assert len(set(windows)) == len(windows), f"offset {offset}: no window twice"
    np.testing.assert_array_equal(a["budget"], [BUDGETS[int(o)] for o in offsets])
    assert (seeds >= HELDOUT_SEED_BASE).all(), "pairs come from held-out seeds only"
    env = make_env(task_id)
    try:
        like = env.get_state()
        for pair in pairs:
            initial = SimState.from_vector(pair.initial_state, like=like)
            assert not success(initial, pair.goal), f"pair {pair.row} is solved at step 0"
            assert np.isfinite(pair.actions).all() and pair.actions.shape == (pair.offset, env.task.spec.action_dim)
    finally:
        env.close()


@pytest.mark.parametrize("task_id", SHIPPED)
def test_a_few_pairs_replay_to_success(task_id):
    pairs = load_pairs(task_id)
    env = make_env(task_id)
    try:
        for pair in pairs.with_offset(12)[:2]:
            record = play_pair(env, pair, replay_actions(pair), steps=pair.offset)
            assert record.success and record.steps <= pair.offset, f"pair {pair.row}"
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


def test_pairs_load_once_read_only_and_a_replaced_file_is_checked_again(tmp_path):
    task_id = SHIPPED[0]
    shutil.copy(MANIFEST_PATH, tmp_path / MANIFEST_PATH.name)
    shutil.copy(pair_path(task_id), pair_path(task_id, tmp_path))
    first = load_pairs(task_id, tmp_path)
    assert load_pairs(task_id, tmp_path) is first  # loaded and hashed once
    with pytest.raises(ValueError, match="read-only"):
        first.arrays["goal_object_pose"][0, 0] += 1.0  # what the next caller reads cannot change
    with np.load(pair_path(task_id)) as data:
        arrays = {name: data[name] for name in data.files}
    arrays["goal_object_pose"][0, 0] += 1e-6
    replacement = tmp_path / "replacement.npz"
    np.savez_compressed(replacement, **arrays)
    replacement.replace(pair_path(task_id, tmp_path))  # a new file where the old one was
    with pytest.raises(BenchmarkIntegrityError, match="content hash"):
        load_pairs(task_id, tmp_path)


@pytest.mark.parametrize("task_id", SHIPPED)
def test_the_first_heldout_episode_regenerates_the_shipped_starts_and_actions_bit_for_bit(task_id):
    """Initial states and actions come from the live expert run; goals from replaying
    them (checked by the replay tests below)."""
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
        assert 0 <= start <= episode.steps - offset
        assert episode.states[start].same_as(pairs.arrays["initial_state"][row]), f"row {row}"
        np.testing.assert_array_equal(pairs.arrays["actions"][row, :offset],
                                      np.stack(episode.actions[start:start + offset]))


_REPLAY = """
import json, sys
from pathlib import Path
import numpy as np
from cw_server import make_env
from cw_server.data.pairs import load_pairs
from cw_server.sim.state import SimState
directory, task_id, rows = Path(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
pairs = load_pairs(task_id, directory)
env = make_env(task_id)
exact = []
for row in rows:
    pair = pairs[row]
    env.reset(options={"state": SimState.from_vector(pair.initial_state, like=env.get_state())})
    for action in pair.actions:
        env.step(action)
    exact.append(env.get_state().same_as(pair.goal_state))
print(json.dumps(exact))
"""


def replays_exactly_in_a_fresh_process(directory: Path, task_id: str, rows: list[int]) -> list[bool]:
    """Per pair row: whether restoring its initial state and executing its actions in a new
    Python process reaches the stored goal state bit for bit."""
    result = subprocess.run([sys.executable, "-c", _REPLAY, str(directory), task_id, json.dumps(rows)],
                            capture_output=True, text=True, check=True, cwd=Path(__file__).parents[2])
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_shipped_pairs_replay_to_their_goal_bit_for_bit_in_a_fresh_process():
    pairs = load_pairs("insertion_usb")
    rows = [int(np.flatnonzero(pairs.arrays["offset"] == offset)[k]) for offset in (12, 48) for k in (0, 1)]
    assert replays_exactly_in_a_fresh_process(MANIFEST_PATH.parent, "insertion_usb", rows) == [True] * len(rows)


SMALL_TASK, SMALL_PAIRS, SMALL_CONTACT = "exploration_search", 3, 2


@pytest.fixture(scope="module")
def small_benchmark(tmp_path_factory):
    """A 3-pairs-per-offset benchmark of one short task, built in one and in two processes."""
    dims = {SMALL_TASK: make_env(SMALL_TASK).task.spec.action_dim}
    tiny = {"pairs_per_offset": SMALL_PAIRS, "contact_pairs_per_offset": SMALL_CONTACT, "contact_tries": 2}
    serial = build_pairs([SMALL_TASK], dims, workers=1, **tiny)[SMALL_TASK]
    parallel = build_pairs([SMALL_TASK], dims, workers=2, **tiny)[SMALL_TASK]
    directory = tmp_path_factory.mktemp("benchmark")
    # An older manifest (major version 1, which had no `benchmark_major`) the write must replace.
    older = {key: value for key, value in json.loads(MANIFEST_PATH.read_text()).items() if key != "benchmark_major"}
    (directory / MANIFEST_PATH.name).write_text(json.dumps(older))
    manifest = write_benchmark({SMALL_TASK: (serial.pairs(), serial.manifest_entry())}, directory)
    return serial, parallel, directory, manifest


def test_the_build_does_not_depend_on_the_worker_count(small_benchmark):
    serial, parallel, _, _ = small_benchmark
    assert serial.pairs().sha256 == parallel.pairs().sha256
    assert serial.manifest_entry() == parallel.manifest_entry()


def test_built_pairs_take_one_start_per_episode_and_none_solved_at_step_0(small_benchmark):
    serial, _, directory, manifest = small_benchmark
    pairs = load_pairs(SMALL_TASK, directory)
    assert manifest["benchmark_version"].startswith(f"cw-bench-{BENCHMARK_MAJOR}-") and BENCHMARK_MAJOR == 4
    assert sorted(manifest["tasks"]) == [SMALL_TASK], "a manifest of another major version is replaced whole"
    env = make_env(SMALL_TASK)
    try:
        like = env.get_state()
        for offset in OFFSETS:
            chosen = pairs.with_offset(offset)  # the paper slice
            assert len(chosen) == SMALL_PAIRS
            assert len({p.episode_seed for p in chosen}) == SMALL_PAIRS
            for pair in chosen:
                assert not success(SimState.from_vector(pair.initial_state, like=like), pair.goal)
        first = pairs.with_offset(12)[0]
        live = run_expert_episode(env, first.episode_seed, manifest["expert_noise"], env.task.spec.max_episode_steps)
    finally:
        env.close()
    np.testing.assert_array_equal(first.initial_state, live.states[first.start].to_vector())
    np.testing.assert_array_equal(first.actions, np.stack(live.actions[first.start:first.start + 12]))
    entry = manifest["tasks"][SMALL_TASK]
    episodes_per_offset = {o: entry["heldout_episodes"] - entry["too_short"][str(o)]
                           - entry["solved_at_start_rejected"][str(o)] for o in map(str, OFFSETS)}
    assert min(episodes_per_offset.values()) == SMALL_PAIRS, "the build stops once every offset is full"


def test_a_seed_range_that_cannot_fill_every_offset_is_a_clear_error(monkeypatch):
    from cw_server.data import pair_builder

    monkeypatch.setattr(pair_builder, "MAX_CANDIDATE_EPISODES", 2)
    with pytest.raises(pair_builder.PairBuildError, match="2 held-out candidate episodes gave only"):
        build_pairs([SMALL_TASK], {SMALL_TASK: 7}, workers=1, pairs_per_offset=SMALL_PAIRS)


def test_built_pairs_replay_to_their_goal_bit_for_bit_in_a_fresh_process(small_benchmark):
    _, _, directory, _ = small_benchmark
    rows = list(range(len(load_pairs(SMALL_TASK, directory))))
    assert replays_exactly_in_a_fresh_process(directory, SMALL_TASK, rows) == [True] * len(rows)


def test_goal_observations_are_rendered_from_the_goal_state():
    from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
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


def test_contact_labels_and_the_contact_slice_match_a_fresh_reach_run(small_benchmark):
    """Every stored label is what the reach baseline, played afresh through the episode
    recorder, does on the pair; the contact slice holds only pairs reach fails, from the
    same episodes as its offset's paper pairs, at other starts, numbered after them."""
    from cw_server.eval.players import BaselinePlayer

    serial, _, directory, manifest = small_benchmark
    pairs = load_pairs(SMALL_TASK, directory)
    assert pairs.labelled
    player = BaselinePlayer("reach", SMALL_TASK)
    try:
        records = {row: player.play_one(0, pairs[row]) for row in range(len(pairs))}
    finally:
        player.close()
    for row, record in records.items():
        assert record["success"] is (not pairs[row].contact), row
        assert record["contact"] is pairs[row].contact and record["episode"] == pairs[row].episode
    found = manifest["tasks"][SMALL_TASK]["contact_slice"]["pairs_per_offset"]
    assert sum(found.values()) > 0, "exploration_search's reach fails some window of its first episodes"
    for offset in OFFSETS:
        paper, contact = pairs.with_offset(offset), pairs.with_offset(offset, "contact")
        assert len(contact) == found[str(offset)] <= SMALL_CONTACT
        starts = {p.episode_seed: p.start for p in paper}
        for pair in contact:
            assert pair.contact and pair.pair_slice == "contact" and pair.pair >= len(paper)
            assert pair.episode_seed in starts and pair.start != starts[pair.episode_seed]
            assert pairs.at(offset, pair.pair).row == pair.row
        assert len({p.episode_seed for p in contact}) == len(contact), "one contact pair per episode"
        labelled = sum(bool(p.contact) for p in paper)
        assert manifest["tasks"][SMALL_TASK]["contact_pairs_per_offset"][str(offset)] == labelled


def test_the_contact_search_leaves_the_paper_slice_as_it_was(small_benchmark):
    serial, _, _, _ = small_benchmark
    dims = {SMALL_TASK: make_env(SMALL_TASK).task.spec.action_dim}
    plain = build_pairs([SMALL_TASK], dims, workers=1, pairs_per_offset=SMALL_PAIRS, contact_tries=0)[SMALL_TASK]
    searched, unsearched = serial.pairs().arrays, plain.pairs().arrays
    paper = searched["pair_slice"] == 0
    assert (unsearched["pair_slice"] == 0).all() and paper.sum() == len(unsearched["offset"])
    for name, column in unsearched.items():
        np.testing.assert_array_equal(searched[name][paper], column, err_msg=name)


def test_the_dev_split_is_written_elsewhere_only_with_write(capsys, tmp_path):
    """`--out` redirects a dev build's files (a new version built beside the shipped one);
    without `--write` there is nothing to redirect, and the command says so before it runs."""
    from cw_server.cli.main import main

    assert main(["pairs", "build", "--tasks", "exploration_search", "--out", str(tmp_path)]) == 2
    assert "add --write" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


class _Stop(Exception):
    pass


def test_a_stopped_build_resumes_from_its_journal_with_the_same_pairs(small_benchmark, tmp_path):
    """Kill-and-rerun, in process: the first run stops after 4 candidates (the journal
    holds them), the second loads them, runs only what is missing, and draws exactly the
    pairs of an uninterrupted build; a journal written by other code is not trusted."""
    from cw_server.data.pair_builder import CONTACT_TRIES, DEV_DRAW
    from cw_server.data.pair_journal import CandidateJournal

    serial, _, _, _ = small_benchmark
    dims = {SMALL_TASK: make_env(SMALL_TASK).task.spec.action_dim}
    tiny = {"pairs_per_offset": SMALL_PAIRS, "contact_pairs_per_offset": SMALL_CONTACT, "contact_tries": 2}
    journal = CandidateJournal(tmp_path, SMALL_TASK, DEV_DRAW, 2)
    lines: list[str] = []

    def stop_after_four(line: str) -> None:
        lines.append(line)
        if len(lines) == 4:
            raise _Stop

    with pytest.raises(_Stop):
        build_pairs([SMALL_TASK], dims, workers=1, progress=stop_after_four, stores={SMALL_TASK: journal}, **tiny)
    assert sorted(journal.load()) == [0, 1, 2, 3]
    rerun: list[str] = []
    resumed = build_pairs([SMALL_TASK], dims, workers=1, progress=rerun.append, stores={SMALL_TASK: journal},
                          **tiny)[SMALL_TASK]
    assert resumed.pairs().sha256 == serial.pairs().sha256
    assert resumed.manifest_entry() == serial.manifest_entry()
    assert rerun[0] == f"{SMALL_TASK}: resuming with 4 journalled candidates"
    assert len(rerun) - 1 == len(serial.results) - 4, "the journalled candidates are not run again"
    foreign = CandidateJournal(tmp_path, SMALL_TASK, DEV_DRAW, 2, fingerprint="other code")
    assert foreign.load() == {}
    assert CandidateJournal(tmp_path, SMALL_TASK, DEV_DRAW, CONTACT_TRIES).load() == {}, "other tries: not trusted"
    journal.discard()
    assert not tmp_path.joinpath(SMALL_TASK).exists()


def test_the_journal_fingerprint_reads_code_not_its_comments_or_docstrings(tmp_path):
    from cw_server.data.pair_journal import _code

    sources = {"original": '"""A module."""\nX = 1  # why\ndef f():\n    """Doc."""\n    return X\n',
               "reworded": '"""Another module text."""\nX = 1\ndef f():\n    """Other words."""\n    return X\n',
               "changed": '"""A module."""\nX = 2  # why\ndef f():\n    """Doc."""\n    return X\n'}
    code = {}
    for name, text in sources.items():
        (tmp_path / f"{name}.py").write_text(text)
        code[name] = _code(tmp_path / f"{name}.py")
    assert code["original"] == code["reworded"] and code["original"] != code["changed"]
