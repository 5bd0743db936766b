"""Demonstration datasets in the ReplayBuffer layout of the paper's public code.

    PATH/                    a zarr group, zarr format 2 (readable by zarr 2 and zarr 3)
      data/action            float32 (N, action_dim)
      data/state             float64 (N, S): SimState.to_vector() of the state action t was taken in
      data/<observation>     one array per recorded modality, shape/dtype from MODALITY_SPECS
      meta/episode_ends      int64 (E,): cumulative end frame of each episode
      manifest.json          written by the collector; the commit record (see below)

Every episode is concatenated along axis 0; frame t of an episode holds the observation
and state before action t. Arrays are chunked along axis 0 only, about 1 MiB per chunk
(a few frames of an image, hundreds of low-dimensional frames), compressed with Blosc zstd.

Commit protocol: an episode's frames are appended to every data array, then its end to
`meta/episode_ends`, then the collector rewrites the manifest. The manifest is the last
word: `DatasetWriter.truncate(n)` cuts `episode_ends` back to the manifest's `n` episodes and
every data array back to the last committed end, so whatever a killed process wrote after
its last commit disappears. The reader applies the same rule without writing.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numcodecs
import numpy as np
import zarr

from cw_client.shared.modalities import MODALITY_SPECS

MANIFEST_NAME = "manifest.json"
DATA_GROUP = "data"
META_GROUP = "meta"
EPISODE_ENDS = "episode_ends"
ACTION = "action"
STATE = "state"

TARGET_CHUNK_BYTES = 1 << 20
MAX_CHUNK_FRAMES = 1024


class DatasetError(RuntimeError):
    """The dataset on disk is not what the caller expects, or is inconsistent."""


@dataclass(frozen=True)
class ArraySpec:
    """Per-frame shape and dtype of one data array."""

    shape: tuple[int, ...]
    dtype: np.dtype

    @property
    def frame_bytes(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * np.dtype(self.dtype).itemsize


def dataset_specs(action_dim: int, state_dim: int, modalities: Iterable[str] = ()) -> dict[str, ArraySpec]:
    """The data arrays of a dataset: action, state, then each observation key."""
    specs = {ACTION: ArraySpec((action_dim,), np.dtype(np.float32)),
             STATE: ArraySpec((state_dim,), np.dtype(np.float64))}
    for key in modalities:
        spec = MODALITY_SPECS[key]
        specs[key] = ArraySpec(tuple(spec.shape), np.dtype(spec.dtype))
    return specs


def chunk_frames(spec: ArraySpec) -> int:
    """Frames per chunk: the largest power of two within TARGET_CHUNK_BYTES (1..1024)."""
    frames = max(1, TARGET_CHUNK_BYTES // max(1, spec.frame_bytes))
    return int(min(MAX_CHUNK_FRAMES, 1 << (int(frames).bit_length() - 1)))


def compressor() -> numcodecs.abc.Codec:
    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)


def read_manifest(path: str | Path) -> dict | None:
    file = Path(path) / MANIFEST_NAME
    if not file.exists():
        return None
    with open(file, encoding="utf-8") as f:
        return json.load(f)


def _check_ends(ends: np.ndarray) -> None:
    if ends.size and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        raise DatasetError(f"meta/{EPISODE_ENDS} is not strictly increasing and positive: {ends.tolist()}")


class DatasetWriter:
    """Create or reopen a dataset at `path` with exactly the data arrays of `specs`."""

    def __init__(self, path: str | Path, specs: Mapping[str, ArraySpec]) -> None:
        self.path = Path(path)
        self.specs = dict(specs)
        self.path.mkdir(parents=True, exist_ok=True)
        for stale in self.path.rglob("*.partial"):  # zarr's temp files from a killed write
            stale.unlink(missing_ok=True)
        self.root = zarr.open_group(str(self.path), mode="a", zarr_format=2)
        data = self.root.require_group(DATA_GROUP)
        meta = self.root.require_group(META_GROUP)
        existing = set(data.array_keys())
        extra = existing - set(self.specs)
        if extra:
            raise DatasetError(f"{self.path} holds data arrays {sorted(extra)} that this collection does not record")
        self.arrays: dict[str, zarr.Array] = {}
        for key, spec in self.specs.items():
            if key in existing:
                array = data[key]
                if tuple(array.shape[1:]) != spec.shape or np.dtype(array.dtype) != spec.dtype:
                    raise DatasetError(f"data/{key} in {self.path} has frames {tuple(array.shape[1:])} {array.dtype}, "
                                       f"expected {spec.shape} {spec.dtype}")
            else:
                array = data.create_array(key, shape=(0, *spec.shape), dtype=spec.dtype,
                                          chunks=(chunk_frames(spec), *spec.shape), compressors=compressor())
            self.arrays[key] = array
        if EPISODE_ENDS in set(meta.array_keys()):
            self.ends_array = meta[EPISODE_ENDS]
        else:
            self.ends_array = meta.create_array(EPISODE_ENDS, shape=(0,), dtype=np.int64, chunks=(MAX_CHUNK_FRAMES,),
                                                compressors=None)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self.arrays)

    @property
    def episode_ends(self) -> np.ndarray:
        return np.asarray(self.ends_array[:], dtype=np.int64)

    @property
    def num_episodes(self) -> int:
        return int(self.ends_array.shape[0])

    def frames(self, key: str) -> int:
        return int(self.arrays[key].shape[0])

    def truncate(self, num_episodes: int | None = None) -> int:
        """Drop everything after the last committed episode; return the committed frame count.

        `num_episodes` (the manifest's count) cuts `episode_ends` back to that many entries;
        without it every entry of `episode_ends` counts as committed."""
        ends = self.episode_ends
        if num_episodes is not None:
            if ends.size < num_episodes:
                raise DatasetError(f"{self.path}: the manifest records {num_episodes} episodes, "
                                   f"meta/{EPISODE_ENDS} only {ends.size}")
            if ends.size > num_episodes:
                self.ends_array.resize((num_episodes,))
            ends = ends[:num_episodes]
        _check_ends(ends)
        committed = int(ends[-1]) if ends.size else 0
        for key, array in self.arrays.items():
            if array.shape[0] < committed:
                raise DatasetError(f"{self.path}: data/{key} has {array.shape[0]} frames, "
                                   f"the committed episodes need {committed}")
            if array.shape[0] > committed:
                array.resize((committed, *array.shape[1:]))
        return committed

    def append_frames(self, frames: Mapping[str, np.ndarray]) -> int:
        """Append one episode's frames to every data array (not yet committed); return T."""
        missing, extra = set(self.arrays) - set(frames), set(frames) - set(self.arrays)
        if missing or extra:
            raise ValueError(f"frames must hold exactly {sorted(self.arrays)}; missing {sorted(missing)}, "
                             f"unexpected {sorted(extra)}")
        lengths = {key: len(values) for key, values in frames.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"every key needs the same number of frames: {lengths}")
        arrays = {}
        for key, spec in self.specs.items():  # check every key before writing any
            values = np.asarray(frames[key])
            if values.shape[1:] != spec.shape:
                raise ValueError(f"{key}: frames of shape {values.shape[1:]}, expected {spec.shape}")
            arrays[key] = values.astype(spec.dtype, copy=False)
        for key, array in self.arrays.items():
            array.append(arrays[key], axis=0)
        return next(iter(lengths.values()))

    def end_episode(self) -> int:
        """Commit the frames appended since the last end as one episode; return its end."""
        lengths = {key: array.shape[0] for key, array in self.arrays.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"data arrays differ in length: {lengths}")
        end = next(iter(lengths.values()))
        ends = self.episode_ends
        if ends.size and end <= ends[-1]:
            raise DatasetError(f"no frames appended since the last episode end {int(ends[-1])}")
        self.ends_array.append(np.array([end], dtype=np.int64))
        return end

    def append_episode(self, frames: Mapping[str, np.ndarray]) -> int:
        if not len(next(iter(frames.values()))):
            raise ValueError("an episode needs at least one frame")
        self.append_frames(frames)
        return self.end_episode()


class Dataset:
    """Read-only view of the committed episodes of a dataset."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not (self.path / ".zgroup").exists() and not (self.path / "zarr.json").exists():
            raise DatasetError(f"{self.path} is not a zarr dataset")
        self.root = zarr.open_group(str(self.path), mode="r")
        self.manifest = read_manifest(self.path)
        ends = np.asarray(self.root[META_GROUP][EPISODE_ENDS][:], dtype=np.int64)
        if self.manifest is not None:  # entries past the manifest's are not committed
            ends = ends[: len(self.manifest["episode_seeds"])]
        _check_ends(ends)
        self.episode_ends = ends
        data = self.root[DATA_GROUP]
        self.data = {key: data[key] for key in sorted(data.array_keys())}
        short = {k: a.shape[0] for k, a in self.data.items() if a.shape[0] < self.num_frames}
        if short:
            raise DatasetError(f"{self.path}: data arrays {short} are shorter than episode_ends ({self.num_frames})")

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self.data)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.size)

    def __len__(self) -> int:
        return self.num_episodes

    @property
    def num_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.episode_ends.size else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    @property
    def seeds(self) -> list[int] | None:
        return None if self.manifest is None else list(self.manifest["episode_seeds"])

    def episode_slice(self, index: int) -> slice:
        if not -self.num_episodes <= index < self.num_episodes:
            raise IndexError(f"episode {index} of {self.num_episodes}")
        index %= self.num_episodes
        start = int(self.episode_ends[index - 1]) if index else 0
        return slice(start, int(self.episode_ends[index]))

    def episode(self, index: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Arrays of one episode, {key: (T, ...)}; all keys unless `keys` names some."""
        span = self.episode_slice(index)
        return {key: np.asarray(self.data[key][span]) for key in (self.keys if keys is None else keys)}


def load_dataset(path: str | Path) -> Dataset:
    return Dataset(path)
