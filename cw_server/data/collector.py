"""The demonstration collection loop: expert episodes -> dataset, resumable.

Candidate episode i of a partition (train or held-out seeds) uses seed
`episode_seed(partition, i)`: the environment is reset
with it and the noisy expert's generator is `default_rng(seed)`. An episode runs until the
task reports completion or the step cap; one that does not complete is discarded and its
seed recorded as skipped. Each finished candidate is committed (frames, then
`meta/episode_ends`, then the manifest, replaced atomically), so re-running the same
command continues after the last recorded or skipped seed, and a killed process loses at
most the episode it was in.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TextIO

import numpy as np

from cw_client.shared.atomic import atomic_write
from cw_client.shared.modalities import ALL_MODALITIES, validate_modalities
from cw_server import provenance
from cw_server.data.dataset import (
    MANIFEST_NAME,
    DatasetError,
    DatasetWriter,
    chunk_frames,
    dataset_specs,
    read_manifest,
)
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import read_manifest as read_benchmark_manifest
from cw_server.data.partitions import Partition, episode_seed
from cw_server.env import ContactWorldEnv, make_env
from cw_server.sim.state import SimState

MANIFEST_FORMAT = "contactworld-pybullet-demos"
MANIFEST_VERSION = 1
LOCK_NAME = ".collect.lock"
MAX_CONSECUTIVE_SKIPS = 50


@dataclass(frozen=True)
class CollectConfig:
    task: str
    out: Path
    episodes: int | None = None  # total recorded episodes wanted; None: the paper's count
    modalities: tuple[str, ...] = ()
    partition: Partition = Partition.TRAIN  # recorded as the manifest's "split", as ever
    noise: float = 0.1
    max_steps: int | None = None  # per-episode cap; None: the task's max_episode_steps
    progress: bool = True


@dataclass(frozen=True)
class CollectResult:
    path: Path
    episodes: int  # recorded episodes in the dataset
    new_episodes: int  # recorded by this call
    skipped: int  # skipped seeds in the dataset
    steps: int  # steps simulated by this call (skipped episodes included)
    seconds: float  # wall time of this call's episodes
    steps_per_second: float  # of this call
    overall_steps_per_second: float  # over every session of the dataset


def parse_modalities(text: str | None) -> tuple[str, ...]:
    """'' or None -> none, 'all' -> every key, else a comma-separated list of keys."""
    if text is None or not text.strip():
        return ()
    if text.strip() == "all":
        return ALL_MODALITIES
    return validate_modalities([part.strip() for part in text.split(",") if part.strip()])


def software_versions() -> dict:
    return provenance.software_versions("numpy", "pybullet", "zarr", "numcodecs", "torch")


def benchmark_version() -> str | None:
    """The shipped benchmark's version, or None where no (readable) benchmark is shipped."""
    try:
        return read_benchmark_manifest().get("benchmark_version")
    except (OSError, ValueError, AttributeError):
        return None


def write_manifest(path: Path, manifest: dict) -> None:
    """Atomically replace PATH/manifest.json (`cw_client.shared.atomic`)."""
    atomic_write(path / MANIFEST_NAME, (json.dumps(manifest, indent=1) + "\n").encode("utf-8"))


class _Lock:
    """An exclusive advisory lock on the dataset folder (released by the kernel on kill)."""

    def __init__(self, path: Path) -> None:
        self.file = open(path / LOCK_NAME, "a")
        try:
            import fcntl
        except ImportError:  # not POSIX: no locking
            return
        try:
            fcntl.flock(self.file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.file.close()
            raise DatasetError(f"another `cw-server collect` is writing {path}") from None

    def close(self) -> None:
        self.file.close()


class Progress:
    """One self-overwriting line on a terminal; one line per episode otherwise."""

    def __init__(self, stream: TextIO | None, total: int, done: int, label: str) -> None:
        self.stream, self.total, self.label = stream, total, label
        self.start_done = done
        self.start = time.perf_counter()
        self.last = 0.0
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.width = 0

    def update(self, done: int, skipped: int, steps: int, force: bool = False) -> None:
        if self.stream is None:
            return
        now = time.perf_counter()
        if not force and (not self.tty or now - self.last < 0.2):
            return
        self.last = now
        elapsed = now - self.start
        rate = steps / elapsed if elapsed > 0 else 0.0
        new = done - self.start_done
        eta = "--" if new <= 0 else _duration(elapsed / new * max(0, self.total - done))
        line = (f"{self.label}: {done}/{self.total} episodes ({skipped} skipped) | {steps} steps | "
                f"{rate:.1f} steps/s | ETA {eta}")
        if self.tty:
            self.stream.write("\r" + line.ljust(self.width))
            self.width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None and self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{seconds:02d}s"


def _new_manifest(config: CollectConfig, env: ContactWorldEnv, max_steps: int, target: int) -> dict:
    state = env.get_state()
    specs = dataset_specs(env.task.spec.action_dim, state.to_vector().size, config.modalities)
    now = provenance.now()
    return {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "task": config.task,
        "split": config.partition.value,
        "modalities": list(config.modalities),
        "noise": float(config.noise),
        "max_steps": max_steps,
        "target_episodes": target,
        "seed_rule": "episode i of the partition: seed cw_server.data.partitions.episode_seed(partition, i); "
                     "env.reset(seed=seed), expert rng numpy.random.default_rng(seed)",
        "episode_seeds": [],
        "episode_lengths": [],
        "skipped_seeds": [],
        "num_frames": 0,
        "state_fields": [[f.name, int(getattr(state, f.name).size)] for f in fields(SimState)],
        "arrays": {key: {"frame_shape": list(spec.shape), "dtype": spec.dtype.str, "chunk_frames": chunk_frames(spec)}
                   for key, spec in specs.items()},
        "collection": {"seconds": 0.0, "simulated_steps": 0, "steps_per_second": None},
        "software": software_versions(),
        "benchmark_version": benchmark_version(),
        "sessions": [],
        "created": now,
        "updated": now,
    }


def _check_matches(manifest: dict, config: CollectConfig, max_steps: int, path: Path) -> None:
    if manifest.get("format") != MANIFEST_FORMAT:
        raise DatasetError(f"{path}/{MANIFEST_NAME} is not a cw-server collect manifest")
    wanted = {"task": config.task, "partition": config.partition.value, "modalities": sorted(config.modalities),
              "noise": float(config.noise), "max_steps": max_steps}
    found = {"task": manifest.get("task"), "partition": manifest.get("split"),
             "modalities": sorted(manifest.get("modalities", [])), "noise": manifest.get("noise"),
             "max_steps": manifest.get("max_steps")}
    differ = [k for k in wanted if found[k] != wanted[k]]
    if "noise" in differ and isinstance(found["noise"], (int, float)) and abs(found["noise"] - wanted["noise"]) < 1e-12:
        differ.remove("noise")
    if differ:
        details = "; ".join(f"{k}: dataset has {found[k]!r}, command asks for {wanted[k]!r}" for k in differ)
        raise DatasetError(f"cannot resume {path}: it was collected with different settings ({details}). "
                           f"Use the same settings or another --out.")


def _record_episode(env: ContactWorldEnv, noise: float, seed: int, max_steps: int,
                    on_step) -> tuple[dict[str, np.ndarray] | None, int]:
    """Run one expert episode; return (frames, steps), frames None when it did not complete."""
    episode = run_expert_episode(env, seed, noise, max_steps, on_step)
    if not episode.completed:
        return None, episode.steps
    frames = {"action": np.stack(episode.actions),
              "state": np.stack([state.to_vector() for state in episode.states[:-1]])}
    frames.update({key: np.stack(values) for key, values in episode.observations.items()})
    return frames, episode.steps


def collect(config: CollectConfig, stream: TextIO | None = sys.stderr) -> CollectResult:
    """Collect (or continue collecting) the dataset described by `config` at `config.out`."""
    config = replace(config, partition=Partition(config.partition), out=Path(config.out),
                     modalities=validate_modalities(tuple(config.modalities)))
    if not config.noise >= 0:
        raise ValueError(f"noise must be >= 0, got {config.noise}")
    out = config.out
    stream = stream if config.progress else None
    env = make_env(config.task, modalities=config.modalities)
    lock = None
    try:
        spec = env.task.spec
        max_steps = spec.max_episode_steps if config.max_steps is None else int(config.max_steps)
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        target = spec.paper_demos if config.episodes is None else int(config.episodes)
        if target < 0:
            raise ValueError(f"episodes must be >= 0, got {target}")
        out.mkdir(parents=True, exist_ok=True)
        lock = _Lock(out)
        manifest = read_manifest(out)
        if manifest is None:
            leftovers = [p.name for p in out.iterdir()
                         if p.name != LOCK_NAME and not p.name.startswith(f".{MANIFEST_NAME}")]
            if leftovers:
                raise DatasetError(f"{out} is not empty and has no {MANIFEST_NAME}: not a dataset to resume "
                                   f"(found {sorted(leftovers)[:5]})")
            manifest = _new_manifest(config, env, max_steps, target)
            write_manifest(out, manifest)  # before any array: a folder with arrays always has a manifest
        else:
            _check_matches(manifest, config, max_steps, out)
        writer = DatasetWriter(out, dataset_specs(spec.action_dim, env.get_state().to_vector().size, config.modalities))
        committed = writer.truncate(len(manifest["episode_seeds"]))
        expected_ends = np.cumsum(manifest["episode_lengths"], dtype=np.int64)
        if not np.array_equal(writer.episode_ends, expected_ends):
            raise DatasetError(f"{out}: meta/episode_ends {writer.episode_ends.tolist()[:10]}... disagrees with the "
                               f"manifest's episode lengths")
        for leftover in out.glob(f".{MANIFEST_NAME}.*.tmp"):
            leftover.unlink(missing_ok=True)

        manifest["target_episodes"] = target
        manifest["sessions"].append({"started": provenance.now(), "software": software_versions()})
        manifest["software"] = manifest["sessions"][-1]["software"]
        base = episode_seed(config.partition, 0)
        tried = manifest["episode_seeds"] + manifest["skipped_seeds"]
        index = max(tried) - base + 1 if tried else 0

        label = f"collect {config.task} ({config.partition.value})"
        progress = Progress(stream, target, len(manifest["episode_seeds"]), label)
        session_steps, session_new, consecutive_skips = 0, 0, 0
        session_start = mark = time.perf_counter()
        steps_counter = [0]

        def on_step() -> None:
            steps_counter[0] += 1
            progress.update(len(manifest["episode_seeds"]), len(manifest["skipped_seeds"]), steps_counter[0])

        progress.update(len(manifest["episode_seeds"]), len(manifest["skipped_seeds"]), 0, force=True)
        while len(manifest["episode_seeds"]) < target:
            seed = episode_seed(config.partition, index)
            frames, steps = _record_episode(env, config.noise, seed, max_steps, on_step)
            if frames is None:
                manifest["skipped_seeds"].append(seed)
                consecutive_skips += 1
            else:
                committed = writer.append_episode(frames)
                manifest["episode_seeds"].append(seed)
                manifest["episode_lengths"].append(steps)
                manifest["num_frames"] = committed
                session_new += 1
                consecutive_skips = 0
            session_steps += steps
            now = time.perf_counter()
            stats = manifest["collection"]
            stats["seconds"] = round(stats["seconds"] + now - mark, 3)
            stats["simulated_steps"] += steps
            stats["steps_per_second"] = (round(stats["simulated_steps"] / stats["seconds"], 2)
                                         if stats["seconds"] else None)
            mark = now
            manifest["updated"] = provenance.now()
            write_manifest(out, manifest)
            progress.update(len(manifest["episode_seeds"]), len(manifest["skipped_seeds"]), steps_counter[0],
                            force=True)
            index += 1
            if consecutive_skips >= MAX_CONSECUTIVE_SKIPS:
                raise DatasetError(f"the expert failed {consecutive_skips} seeds in a row (last {seed}) within "
                                   f"{max_steps} steps; stopping. Recorded episodes are kept.")
        progress.close()
        seconds = time.perf_counter() - session_start
        return CollectResult(
            path=out, episodes=len(manifest["episode_seeds"]), new_episodes=session_new,
            skipped=len(manifest["skipped_seeds"]), steps=session_steps, seconds=seconds,
            steps_per_second=session_steps / seconds if seconds > 0 and session_steps else 0.0,
            overall_steps_per_second=manifest["collection"]["steps_per_second"] or 0.0)
    finally:
        if lock is not None:
            lock.close()
        env.close()
