"""Rollout videos re-rendered from an episode record.

An episode record carries its pair (task, offset, wire index) and every action played, and
every scored episode starts from a restore of its pair's initial state, so restoring that
state and replaying the actions reproduces the episode exactly, whatever modalities the
submission saw (observations do not touch the physics). Each frame shows the front and
wrist cameras and the right finger's tactile image, tactile depth and force field, above
the same five views of the goal, on the fixed scales of `cw_server.viz.figures`.

Videos are H.264 mp4 in yuv420p (what browsers play) through imageio-ffmpeg; without an
ffmpeg binary they are written as GIF instead, by pillow. Frames play at the control rate
(10 Hz), so a video lasts as long as the episode did. A video of a private test split's
episode shows the split's goals, part of its answer key: it is written with PRIVATE_MODE,
as the split's pair files are.
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from cw_client.shared.atomic import atomic_path
from cw_client.shared.modalities import FRONT, WRIST, tactile_depth_key, tactile_force_field_key, tactile_rgb_key
from cw_server.data.pairs import BENCHMARK_DIR, Pair, goal_observation, load_pairs, read_manifest
from cw_server.env import make_env
from cw_server.sim.state import SimState
from cw_server.viz.figures import contact_sheet, modality_image

VIEWS = (FRONT, WRIST, tactile_rgb_key("right"), tactile_depth_key("right"), tactile_force_field_key("right"))
FPS = 10  # the control rate
DEFAULT_CELL = 236  # px per view: two rows of (236 + 20 label) px = 512 high, five columns = 1180 (padded to 1184)
BLOCK = 16  # H.264 macroblock: frames are padded to a multiple of it
GIF, MP4 = ".gif", ".mp4"
PRIVATE_MODE = 0o600  # a test split's files: readable by their owner only
PUBLIC_MODE = 0o644  # the dev split's videos, served with the site


class VideoError(ValueError):
    """An episode record that cannot be replayed (unknown pair, another benchmark version)."""


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # (H, W, 3) uint8
    t: int  # control steps played before this frame
    info: dict[str, Any]  # the environment's info after those steps (poses, errors, success)


def record_pair(record: dict, directory: Path = BENCHMARK_DIR) -> Pair:
    """The benchmark pair an episode record was played on."""
    try:
        task, offset, index = str(record["task"]), int(record["offset"]), int(record["pair"])
    except (KeyError, TypeError, ValueError) as error:
        raise VideoError(f"not an episode record: {error!r}") from None
    try:
        return load_pairs(task, directory).at(offset, index)
    except KeyError as error:
        raise VideoError(str(error.args[0])) from None
    except IndexError as error:
        raise VideoError(str(error)) from None


def compose(obs: dict[str, np.ndarray], goal: dict[str, np.ndarray], t: int, budget: int, *,
            cell: int = DEFAULT_CELL) -> np.ndarray:
    """One video frame: the views now (top row, the first labelled with the step) and at the
    goal (bottom row)."""
    now = {f"{key} t={t}/{budget}" if i == 0 else key: modality_image(key, obs[key]) for i, key in enumerate(VIEWS)}
    target = {f"goal {key}": modality_image(key, goal[key]) for key in VIEWS}
    return contact_sheet({**now, **target}, columns=len(VIEWS), cell=cell)


def rollout_frames(record: dict, *, cell: int = DEFAULT_CELL, benchmark_version: str | None = None,
                   directory: Path = BENCHMARK_DIR) -> Iterator[Frame]:
    """The episode's frames: its pair's restored initial state, then one frame per action.

    With `benchmark_version` (the entry's), a record scored on other pairs than the ones
    in `directory` is refused rather than replayed on the wrong pair."""
    if benchmark_version is not None:
        current = read_manifest(directory / "MANIFEST.json")["benchmark_version"]
        if current != benchmark_version:
            raise VideoError(f"the episode was scored on benchmark {benchmark_version}; "
                             f"{directory} holds {current}")
    pair = record_pair(record, directory)
    actions = np.asarray(record.get("actions", []), dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != pair.actions.shape[1] or len(actions) > pair.budget:
        raise VideoError(f"the record's actions have shape {actions.shape}; its pair takes at most {pair.budget} "
                         f"actions of size {pair.actions.shape[1]}")
    env = make_env(pair.task_id, modalities=VIEWS)
    try:
        goal = goal_observation(env, pair)
        obs, info = env.reset(options={"state": SimState.from_vector(pair.initial_state, like=env.get_state()),
                                       "goal": pair.goal})
        yield Frame(compose(obs, goal, 0, pair.budget, cell=cell), 0, info)
        for t, action in enumerate(actions, 1):
            obs, _, _, _, info = env.step(action)
            yield Frame(compose(obs, goal, t, pair.budget, cell=cell), t, info)
    finally:
        env.close()


def ffmpeg_executable() -> str | None:
    """imageio-ffmpeg's ffmpeg binary, None where it is not installed."""
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return None


def _padded(image: np.ndarray) -> np.ndarray:
    height, width, _ = image.shape
    pad = ((0, -height % BLOCK), (0, -width % BLOCK), (0, 0))
    return np.pad(image, pad) if any(p[1] for p in pad) else image


def write_video(frames: Iterable[np.ndarray], path: Path, *, fps: int = FPS, gif: bool | None = None,
                mode: int | None = None) -> Path:
    """Write the frames to `path` as mp4, or as GIF (`path` with a .gif suffix) when `gif`
    is true or, by default, when no ffmpeg binary is available. Returns the file written.
    mp4 frames are padded with black to a multiple of 16 pixels (H.264 macroblocks). The
    file appears whole or not at all (`cw_client.shared.atomic.atomic_path`), with permissions
    `mode` when given (else PUBLIC_MODE), and is never readable to others while written."""
    path = Path(path)
    if gif is None:
        gif = path.suffix == GIF or ffmpeg_executable() is None
    final = path.with_suffix(GIF if gif else MP4)
    with atomic_path(final, mode=PUBLIC_MODE if mode is None else mode) as partial:
        (_write_gif if gif else _write_mp4)(frames, partial, fps)
    return final


def _write_mp4(frames: Iterable[np.ndarray], path: Path, fps: int) -> None:
    import imageio_ffmpeg

    writer = None
    try:
        for image in frames:
            image = _padded(np.ascontiguousarray(image, dtype=np.uint8))
            if writer is None:
                writer = imageio_ffmpeg.write_frames(
                    str(path), (image.shape[1], image.shape[0]), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                    macro_block_size=1, quality=None, output_params=["-crf", "18"], ffmpeg_log_level="error")
                writer.send(None)
            writer.send(image.tobytes())
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise VideoError("no frames to write")


def _write_gif(frames: Iterable[np.ndarray], path: Path, fps: int) -> None:
    images = [Image.fromarray(np.asarray(frame, dtype=np.uint8)) for frame in frames]
    if not images:
        raise VideoError("no frames to write")
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)


@dataclass(frozen=True)
class Video:
    path: Path  # the file written (.mp4, or .gif without ffmpeg)
    frames: int
    final_info: dict[str, Any]  # the replay's last info: its errors should be the record's final_errors


def episode_video(record: dict, path: Path, *, cell: int = DEFAULT_CELL, benchmark_version: str | None = None,
                  directory: Path = BENCHMARK_DIR, gif: bool | None = None, mode: int | None = None) -> Video:
    """Re-render an episode record into a video file (see `rollout_frames`, `write_video`)."""
    played: list[Frame] = []  # the last frame written

    def images() -> Iterator[np.ndarray]:
        for frame in rollout_frames(record, cell=cell, benchmark_version=benchmark_version, directory=directory):
            played[:] = [frame]
            yield frame.image

    written = write_video(images(), path, gif=gif, mode=mode)
    return Video(written, played[0].t + 1, played[0].info)
