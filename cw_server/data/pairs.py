"""The held-out initial-goal pairs every score is measured on: built from seeds, shipped
as files, checked by content hash.

Per task and goal offset 12/24/36/48 steps, 100 pairs from 100 different held-out expert
episodes (seeds from `splits`): one start per episode, drawn with a documented seed, and
the goal reached by replaying the held-out actions from that restored start, so replay
reaches every goal exactly; no pair is solved at step 0 (`pair_builder` says how). Each
pair is stored as explicit numbers: initial and goal simulator states, goal poses,
offset, step budget (15/30/45/60) and the held-out actions between them.

The files (`assets/benchmark/<task>.npz`) are named by a content hash computed over the
arrays (not the zip container), recorded in `assets/benchmark/MANIFEST.json`; the
benchmark version `cw-bench-<BENCHMARK_MAJOR>-<hash>` is derived from all task hashes, the
major number naming a generation of the benchmark's physics and pair drawing (1: up to 100
overlapping windows of about 20 episodes per offset, goals from the live run; 2: the
scheme above; 3: as 2, with the insertion tasks' force-limited arm, so their pairs were
rebuilt; 4: the force field's shear is the solver's friction on each pad, which a state now
records (`SimState.pad_frictions`), and every pair is labelled by whether the privileged
`reach` oracle fails it, with a contact slice beside the paper one; the paper slice is
v3's episodes and windows, rebuilt with the friction in their states). The
file layout is the same for all, so an older benchmark still loads. Loading verifies the
hash, and the builder rewrites files only when asked to (`cw-server pairs build --write`).

Files built since the contact label (from benchmark v4) carry two more arrays: `contact`
(bool per row: the privileged `reach` oracle fails the pair, `cw_server.data.difficulty`)
and `pair_slice` (uint8 per row, an index into PAIR_SLICES): the paper-protocol slice
(`paper`, 100 pairs per offset, the rows every score has used) and the `contact` slice
(further pairs from the same held-out episodes that reach fails, `pair_builder`). Contact
rows follow all paper rows in the file, so a pair's wire index (`Pair.pair`, its position
among its offset's rows) is unchanged for the paper slice and runs on past it for the
contact slice (100, 101, ... at offset 12). A file without the arrays holds the paper
slice alone and its pairs' `contact` is None: unknown, never False.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from cw_client.shared.atomic import atomic_write
from cw_client.shared.vocabulary import Split
from cw_server.paths import ASSETS_DIR, INSTALL_HINT, MissingAssetError, require
from cw_server.sim.state import SimState

OFFSETS = (12, 24, 36, 48)
BUDGETS = {12: 15, 24: 30, 36: 45, 48: 60}
PAIRS_PER_OFFSET = 100
PAIR_DRAW_SEED = 20260512  # documented: the start of each episode's pair, per offset (`pair_builder.draw_start`)
EXPERT_NOISE = 0.1
BENCHMARK_MAJOR = 4  # the benchmark's generation (physics and pair drawing); part of its version
BENCHMARK_DIR = ASSETS_DIR / "benchmark"
MANIFEST_PATH = BENCHMARK_DIR / "MANIFEST.json"
BENCHMARK_FORMAT = "contactworld-pybullet-pairs/1"
PAPER_SLICE, CONTACT_SLICE = "paper", "contact"
PAIR_SLICES = (PAPER_SLICE, CONTACT_SLICE)  # the `pair_slice` array holds indices into this


class BenchmarkIntegrityError(RuntimeError):
    """A shipped pair file does not match the hash the manifest records for it."""


@dataclass(frozen=True)
class Pair:
    task_id: str
    row: int  # position in the task's pair file; seeds the planner's stream for the pair
    pair: int  # position among its offset's pairs in file order: the protocol's `pair` (offset 12, pair 0..99)
    offset: int
    budget: int
    initial_state: np.ndarray  # SimState vector
    goal_state: np.ndarray
    goal_object_pose: np.ndarray
    goal_ee_pose: np.ndarray
    actions: np.ndarray  # (offset, action_dim) float32: the held-out actions start -> goal
    episode_seed: int
    start: int
    episode: int = 0  # the held-out episode's index among the file's episodes: identity without the seed
    contact: bool | None = None  # reach fails it (None: a file from before the label)
    pair_slice: str = PAPER_SLICE

    @property
    def goal(self) -> dict[str, np.ndarray]:
        """The goal in the form `success()` accepts."""
        return {"object_pose": self.goal_object_pose, "ee_pose": self.goal_ee_pose}


@dataclass(frozen=True)
class TaskPairs:
    task_id: str
    arrays: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.arrays["offset"])

    def __iter__(self) -> Iterator[Pair]:
        return (self[i] for i in range(len(self)))

    def __getitem__(self, index: int) -> Pair:
        a = self.arrays
        offset = int(a["offset"][index])
        return Pair(
            task_id=self.task_id, row=index, pair=int(np.count_nonzero(a["offset"][:index] == offset)),
            offset=offset, budget=int(a["budget"][index]),
            initial_state=a["initial_state"][index], goal_state=a["goal_state"][index],
            goal_object_pose=a["goal_object_pose"][index], goal_ee_pose=a["goal_ee_pose"][index],
            actions=a["actions"][index, :offset], episode_seed=int(a["episode_seed"][index]),
            start=int(a["start"][index]), episode=int(self._episodes[index]),
            contact=bool(a["contact"][index]) if self.labelled else None,
            pair_slice=PAIR_SLICES[int(self._slices[index])],
        )

    @property
    def labelled(self) -> bool:
        """Whether the file carries contact labels and slices (built from benchmark v4 on)."""
        return "contact" in self.arrays

    @cached_property
    def _episodes(self) -> np.ndarray:
        return np.unique(self.arrays["episode_seed"], return_inverse=True)[1].ravel()

    @cached_property
    def _slices(self) -> np.ndarray:
        return self.arrays["pair_slice"] if "pair_slice" in self.arrays else np.zeros(len(self), dtype=np.uint8)

    def with_offset(self, offset: int, pair_slice: str = PAPER_SLICE) -> list[Pair]:
        """The offset's pairs of one slice, in file order (an unknown slice is a ValueError)."""
        if pair_slice not in PAIR_SLICES:
            raise ValueError(f"no pair slice {pair_slice!r}; slices: {list(PAIR_SLICES)}")
        rows = (self.arrays["offset"] == offset) & (self._slices == PAIR_SLICES.index(pair_slice))
        return [self[int(i)] for i in np.flatnonzero(rows)]

    def at(self, offset: int, pair: int) -> Pair:
        """The pair with wire index `pair` at `offset`, whatever its slice (an episode
        record's `offset` and `pair` name it so); IndexError where there is none."""
        rows = np.flatnonzero(self.arrays["offset"] == offset)
        if not 0 <= pair < len(rows):
            raise IndexError(f"{self.task_id} has no pair {pair} at offset {offset} (it has {len(rows)})")
        return self[int(rows[pair])]

    def slice_counts(self, pair_slice: str) -> dict[str, int]:
        """{offset: pairs of the slice}, every benchmark offset."""
        return {str(offset): len(self.with_offset(offset, pair_slice)) for offset in OFFSETS}

    @property
    def sha256(self) -> str:
        return content_hash(self.arrays)


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over (name, dtype, shape, little-endian bytes) of each array, names sorted."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        array = array.astype(array.dtype.newbyteorder("<"), copy=False)
        digest.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def benchmark_version(task_hashes: dict[str, str], split: str = Split.DEV) -> str:
    """`cw-bench-<major>-<hash>` for the dev split (unchanged since splits exist), with the
    split's name before the hash for any other: `cw-bench-3-test-<hash>`."""
    digest = hashlib.sha256(json.dumps(task_hashes, sort_keys=True).encode()).hexdigest()
    infix = "" if split == Split.DEV else f"{split}-"
    return f"cw-bench-{BENCHMARK_MAJOR}-{infix}{digest[:12]}"


def split_of(manifest: dict) -> str:
    """The split a benchmark manifest describes: the shipped pairs are the public `dev`
    split (manifests written before splits existed say nothing and are `dev` too); a private
    `test` split is built from a secret seed (`pair_builder`) and never leaves its server."""
    return str(manifest.get("split", Split.DEV))


def pair_path(task_id: str, directory: Path = BENCHMARK_DIR) -> Path:
    return directory / f"{task_id}.npz"


def read_manifest(path: Path = MANIFEST_PATH) -> dict:
    if not path.exists():
        raise MissingAssetError(f"no benchmark manifest at {path}: in a checkout, build it with "
                                f"`cw-server pairs build --write`; otherwise {INSTALL_HINT}")
    return json.loads(path.read_text())


_LOADED: dict[tuple[str, str], tuple[tuple[int, ...], TaskPairs]] = {}  # (task, folder) -> (files' stamp, pairs)
_LOADED_MAX = 32


def _stamp(*paths: Path) -> tuple[int, ...]:
    """What tells a file apart from its replacement: inode, size and modification time."""
    return tuple(v for path in paths for stat in (path.stat(),) for v in (stat.st_ino, stat.st_size,
                                                                          stat.st_mtime_ns))


def load_pairs(task_id: str, directory: Path = BENCHMARK_DIR) -> TaskPairs:
    """The shipped pairs of a task, refused unless their content hash matches the manifest.

    Loaded once per process while the files stay the same (loading and hashing a task's
    file takes about 40 ms, and the server's socket loop selects pairs for every `submit`
    and `run_begin`); the arrays are read-only, so no caller can change what the next one
    reads. A replaced file or manifest is loaded and checked again."""
    manifest_path, pair_file = directory / MANIFEST_PATH.name, pair_path(task_id, directory)
    key = (task_id, str(Path(directory).resolve()))
    try:
        stamp = _stamp(manifest_path, pair_file)
    except OSError:  # missing: the full load below says which file and why
        stamp = None
    cached = _LOADED.get(key)
    if stamp is not None and cached is not None and cached[0] == stamp:
        return cached[1]
    pairs = _load_checked(task_id, directory)
    if stamp is not None:
        if len(_LOADED) >= _LOADED_MAX:
            _LOADED.pop(next(iter(_LOADED)))
        _LOADED[key] = (stamp, pairs)
    return pairs


def _load_checked(task_id: str, directory: Path) -> TaskPairs:
    manifest = read_manifest(directory / MANIFEST_PATH.name)
    entry = manifest["tasks"].get(task_id)
    if entry is None:
        raise KeyError(f"the benchmark has no pairs for task {task_id!r}")
    with np.load(require(pair_path(task_id, directory))) as data:
        arrays = {name: data[name] for name in data.files}
    for array in arrays.values():
        array.setflags(write=False)
    pairs = TaskPairs(task_id, arrays)
    if pairs.sha256 != entry["sha256"]:
        raise BenchmarkIntegrityError(
            f"{pair_path(task_id, directory)} has content hash {pairs.sha256[:16]}..., the manifest records "
            f"{entry['sha256'][:16]}...: the benchmark files were changed; rebuild or restore them")
    return pairs


def _npz_writer(arrays: dict[str, Any]) -> Callable[[BinaryIO], None]:
    """What writes `arrays` as an npz file into an open binary file (for atomic_write)."""
    return lambda f: np.savez_compressed(f, **arrays)


def write_benchmark(entries: dict[str, tuple[TaskPairs, dict]], directory: Path = BENCHMARK_DIR, *,
                    split: str = Split.DEV, pair_draw_seed: int | None = PAIR_DRAW_SEED) -> dict:
    """Write pair files and the manifest, merged with the tasks already in it when those
    were drawn the same way (same major version and split); an older manifest is replaced
    whole, so one benchmark version never mixes two ways of drawing pairs. A test split's
    manifest records no draw seed (it is secret), and its files are written 0600: they are
    the split's answer key (held-out actions and goal states)."""
    directory.mkdir(parents=True, exist_ok=True)
    mode = 0o644 if split == Split.DEV else 0o600
    manifest_path = directory / MANIFEST_PATH.name
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    if manifest.get("benchmark_major") != BENCHMARK_MAJOR or split_of(manifest) != split:
        manifest = {"tasks": {}}
    for task_id, (pairs, entry) in entries.items():
        atomic_write(pair_path(task_id, directory), _npz_writer(pairs.arrays), mode=mode)
        manifest["tasks"][task_id] = entry
    manifest["format"], manifest["benchmark_major"] = BENCHMARK_FORMAT, BENCHMARK_MAJOR
    manifest["offsets"], manifest["budgets"] = list(OFFSETS), {str(k): v for k, v in BUDGETS.items()}
    manifest["pair_draw_seed"], manifest["expert_noise"] = pair_draw_seed, EXPERT_NOISE
    if split != Split.DEV:
        manifest["split"] = split
    manifest["benchmark_version"] = benchmark_version({t: e["sha256"] for t, e in sorted(manifest["tasks"].items())},
                                                      split)
    manifest["tasks"] = dict(sorted(manifest["tasks"].items()))
    atomic_write(manifest_path, (json.dumps(manifest, indent=2) + "\n").encode(), mode=mode)
    return manifest


def restore_pair(env, pair: Pair) -> tuple[dict, dict]:
    """Restore the pair's initial state with its goal: how every episode of a pair begins.
    Returns the environment's (obs, info)."""
    return env.reset(options={"state": SimState.from_vector(pair.initial_state, like=env.get_state()),
                              "goal": pair.goal})


def goal_observation(env, pair: Pair) -> dict[str, np.ndarray]:
    """The goal rendered for the modalities `env` was made with, from the stored goal state.

    Goals are stored as states, not images, so one pair file serves every modality
    combination; rendering costs one restore. The environment is left at the goal state:
    restore the initial state (`restore_pair`) before acting. A physics-only environment
    (no modalities) observes nothing and is not restored: its goal observation is {}."""
    if not env.modalities:
        return {}
    obs, _ = env.reset(options={"state": SimState.from_vector(pair.goal_state, like=env.get_state())})
    return obs
