"""A collected dataset as a LeRobotDataset (codebase v3.0), written without LeRobot itself.

`lerobot` pins torch below the version this project runs, and its standalone reader
(`lerobot-dataset`) imports torchvision, which does not load beside our CPU build of torch;
so this module writes LeRobot's documented v3.0 layout directly with pyarrow and PyAV (the
`lerobot` extra), and tests open the result with `LeRobotDataset` where an environment
holding it is available:

    meta/info.json                   codebase_version "v3.0", fps, features, paths, totals
    meta/stats.json                  per feature min, max, mean, std, count, q01 ... q99
    meta/tasks.parquet               one task (the task id), index = task, column task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, where its rows and
                                     video frames lie, its stats (stats/<feature>/<stat>)
    data/chunk-000/file-000.parquet  one row per frame (files roll over at 100 MB)
    videos/<key>/chunk-000/file-000.mp4        the episodes' frames back to back (roll over at 200 MB)

Frames come from `PaperMapping`, so keys, poses and units are those of the paper layout:
`observation.state` [7] is the end-effector pose, `observation.environment_state` [10] the
object pose and counterpart position (`plug_pos`, `plug_quat`, `socket_pos_gt`),
`observation.tactile_force` [420] the right force field in TacSL's units flattened in HWC
order (a taxel's normal and shears adjacent), `observation.tactile_force_left` the left one
when recorded, `action` as collected, and every RGB observation a video
`observation.images.<paper key>` (AV1 by default, LeRobot's own encoding settings). Point
clouds and tactile depth have no LeRobot convention and are left out (listed in
info.json's `contactworld.not_exported`); the paper layout carries them. Everything is
streamed one episode at a time, and the folder appears only once complete (`staged_output`).
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cw_client.shared.modalities import DEPTH, LEFT, MODALITY_SPECS, POINTS, RGB, RIGHT, tactile_force_field_key
from cw_server.data.dataset import ACTION
from cw_server.formats.paper_layout import (
    PLUG_POS,
    PLUG_QUAT,
    POSE,
    POSE_NAMES,
    SOCKET_POS,
    ExportResult,
    PaperMapping,
    ProgressCallback,
    paper_key,
)
from cw_server.formats.staging import staged_output
from cw_server.sim.world import DEFAULT_PHYSICS

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "franka_panda"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STATS_IMAGE_FRAMES = 100  # frames per episode that image statistics are taken from
STATS_IMAGE_STRIDE = 4  # and every 4th pixel of those, per axis
# LeRobot's encoder settings (`encode_video_frames`): AV1, keyframe every 2 frames, crf 30.
VIDEO_OPTIONS = {"libsvtav1": {"g": "2", "crf": "30", "preset": "12"}, "h264": {"g": "2", "crf": "23"},
                 "hevc": {"g": "2", "crf": "28"}}

STATE_KEY = "observation.state"
ENV_STATE_KEY = "observation.environment_state"
TACTILE_FORCE_KEYS = {RIGHT: "observation.tactile_force", LEFT: "observation.tactile_force_left"}
IMAGE_PREFIX = "observation.images."
ENV_STATE_NAMES = ["plug_x", "plug_y", "plug_z", "plug_qx", "plug_qy", "plug_qz", "plug_qw",
                   "socket_x", "socket_y", "socket_z"]
ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]
INDEX_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64",
                  "task_index": "int64"}


def video_key(key: str) -> str:
    """The LeRobot feature of one of our RGB observation keys."""
    return IMAGE_PREFIX + paper_key(key)


def flatten_force_field(field_: np.ndarray) -> np.ndarray:
    """(T, 10, 14, 3) -> (T, 420) in HWC order: taxel (r, c) holds columns 3 (14 r + c) + 0..2."""
    return field_.reshape(len(field_), -1)


class _Stats:
    """LeRobot's per-feature statistics, per episode and aggregated as LeRobot aggregates them
    (`aggregate_feature_stats`: count-weighted means, pooled variance, quantiles averaged by
    count), in constant memory."""

    def __init__(self) -> None:
        self.count = 0
        self.sums: dict[str, np.ndarray] = {}
        self.low: np.ndarray | None = None
        self.high: np.ndarray | None = None

    @staticmethod
    def of(values: np.ndarray, count: int) -> dict[str, np.ndarray]:
        """Statistics over axis 0 of `values` (frames, or sampled pixels of an image feature)."""
        stats = {"min": values.min(axis=0), "max": values.max(axis=0), "mean": values.mean(axis=0),
                 "std": values.std(axis=0), "count": np.array([count])}
        for q, value in zip(QUANTILES, np.quantile(values, QUANTILES, axis=0), strict=True):
            stats[f"q{round(q * 100):02d}"] = value
        return stats

    def add(self, stats: dict[str, np.ndarray]) -> None:
        n = int(stats["count"][0])
        self.count += n
        weighted = {"mean": stats["mean"] * n, "square": (stats["std"] ** 2 + stats["mean"] ** 2) * n}
        weighted.update({k: v * n for k, v in stats.items() if k.startswith("q")})
        for key, value in weighted.items():
            self.sums[key] = self.sums[key] + value if key in self.sums else value
        self.low = stats["min"] if self.low is None else np.minimum(self.low, stats["min"])
        self.high = stats["max"] if self.high is None else np.maximum(self.high, stats["max"])

    def total(self) -> dict[str, np.ndarray]:
        assert self.low is not None and self.high is not None, "no episode added"
        mean = self.sums["mean"] / self.count
        result = {"min": self.low, "max": self.high, "mean": mean,
                  "std": np.sqrt(np.maximum(self.sums["square"] / self.count - mean ** 2, 0.0)),
                  "count": np.array([self.count])}
        result.update({k: v / self.count for k, v in self.sums.items() if k.startswith("q")})
        return result


def _image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics in [0, 1] with LeRobot's (3, 1, 1) shapes, from up to
    STATS_IMAGE_FRAMES frames spread over the episode (LeRobot samples frames as well)."""
    picked = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), STATS_IMAGE_FRAMES)).astype(int))
    pixels = frames[picked, ::STATS_IMAGE_STRIDE, ::STATS_IMAGE_STRIDE].reshape(-1, 3).astype(np.float64) / 255.0
    stats = _Stats.of(pixels, len(picked))
    return {k: v if k == "count" else v.reshape(3, 1, 1) for k, v in stats.items()}


class _ParquetSeries:
    """Tables appended to `pattern`'s chunk files, rolling over to the next file once the
    current one passes `limit_mb` (as LeRobot does)."""

    def __init__(self, root: Path, pattern: str, limit_mb: float) -> None:
        self.root, self.pattern, self.limit = root, pattern, limit_mb * 2**20
        self.chunk_index, self.file_index = 0, 0
        self.writer: pq.ParquetWriter | None = None

    @property
    def path(self) -> Path:
        return self.root / self.pattern.format(chunk_index=self.chunk_index, file_index=self.file_index)

    def write(self, table: pa.Table) -> tuple[int, int]:
        """Append `table`; return the (chunk, file) index it went to."""
        if self.writer is not None and self.path.stat().st_size >= self.limit:
            self.close()
            self.file_index += 1
            if self.file_index == CHUNKS_SIZE:
                self.chunk_index, self.file_index = self.chunk_index + 1, 0
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path, table.schema, compression="snappy")
        self.writer.write_table(table)
        return self.chunk_index, self.file_index

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


@contextmanager
def _scheduling_kept() -> Iterator[None]:
    """Run a call into the encoder and give the calling thread back its scheduling.

    SVT-AV1, when run as root, switches the thread that drives it to real-time SCHED_FIFO
    and never switches it back (measured: policy 0 -> 1 after one encode). Every process
    started from that thread later inherits the policy: a headless Chromium started by
    the same Python process then never finished loading a page with a video. So the
    policy and priority the thread had are restored after every encoder call."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if os.sched_getscheduler(0) != policy or os.sched_getparam(0) != param:
            os.sched_setscheduler(0, policy, param)


class _VideoSeries:
    """One RGB feature's episodes encoded back to back into `videos/<key>/...mp4` files,
    each file's timestamps starting at 0 and frame t of a file shown at t / fps."""

    def __init__(self, root: Path, key: str, fps: int, vcodec: str) -> None:
        self.root, self.key, self.fps, self.vcodec = root, key, fps, vcodec
        self.chunk_index, self.file_index, self.frames = 0, 0, 0
        self.container: Any = None
        self.stream: Any = None

    @property
    def path(self) -> Path:
        return self.root / VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk_index,
                                             file_index=self.file_index)

    def _open(self, height: int, width: int) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr unless told errors only
        with _scheduling_kept():
            self.container = av.open(str(self.path), "w")
            self.stream = self.container.add_stream(self.vcodec, rate=self.fps, options=VIDEO_OPTIONS[self.vcodec])
            self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, "yuv420p"
        self.frames = 0

    def write_episode(self, images: np.ndarray) -> dict[str, float | int]:
        """Encode an episode's (T, H, W, 3) uint8 frames; return where they lie."""
        if self.container is not None and self.path.stat().st_size >= VIDEO_FILE_MB * 2**20:
            self.close()
            self.file_index += 1
            if self.file_index == CHUNKS_SIZE:
                self.chunk_index, self.file_index = self.chunk_index + 1, 0
        if self.container is None:
            self._open(*images.shape[1:3])
        start = self.frames
        with _scheduling_kept():
            for image in images:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                frame.pts, frame.time_base = self.frames, Fraction(1, self.fps)
                self.container.mux(self.stream.encode(frame))
                self.frames += 1
        prefix = f"videos/{self.key}/"
        return {prefix + "chunk_index": self.chunk_index, prefix + "file_index": self.file_index,
                prefix + "from_timestamp": start / self.fps, prefix + "to_timestamp": self.frames / self.fps}

    def close(self) -> None:
        if self.container is not None:
            with _scheduling_kept():
                self.container.mux(self.stream.encode(None))
                self.container.close()
            self.container = self.stream = None


def _video_info(path: Path) -> dict:
    """The `info` LeRobot records for a video feature (`get_video_info`), read from the file."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.base_rate is not None, f"{path} has no frame rate"  # we wrote it with one
        return {"video.height": stream.height, "video.width": stream.width,
                "video.codec": stream.codec_context.codec.canonical_name, "video.pix_fmt": stream.pix_fmt,
                "video.is_depth_map": False, "video.fps": int(stream.base_rate), "video.channels": 3,
                "has_audio": False}


def _vector(values: np.ndarray) -> pa.Array:
    """(T, D) float32 -> a fixed-size list column, the arrow type of datasets' Sequence(length=D)."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _tasks_table(task: str) -> pa.Table:
    """meta/tasks.parquet as pandas writes LeRobot's DataFrame (index = task text), so that
    `pandas.read_parquet` gives back the same index."""
    pandas_meta = {"index_columns": ["__index_level_0__"], "column_indexes": [],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    table = pa.table({"task_index": pa.array([0], pa.int64()), "__index_level_0__": pa.array([task])})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _stats_columns(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, list]:
    return {f"stats/{feature}/{name}": [value.tolist()] for feature, values in stats.items()
            for name, value in values.items()}


class _Features:
    """The LeRobot features of one mapped dataset and how an episode's frames fill them."""

    def __init__(self, mapping: PaperMapping) -> None:
        self.mapping = mapping
        observed = mapping.observations
        # LeRobot key -> paper-layout key
        self.videos = {video_key(k): paper_key(k) for k in observed if MODALITY_SPECS[k].kind == RGB}
        self.forces = {name: paper_key(tactile_force_field_key(finger))
                       for finger, name in TACTILE_FORCE_KEYS.items() if tactile_force_field_key(finger) in observed}
        self.shapes = {paper_key(k): MODALITY_SPECS[k].shape for k in observed}
        self.not_exported = [paper_key(k) for k in observed if MODALITY_SPECS[k].kind in (POINTS, DEPTH)]

    def describe(self) -> dict[str, dict]:
        """info.json's `features` (video `info` filled in once the first file exists)."""
        action_dim = self.mapping.action_dim
        names = ACTION_NAMES[:6] + ACTION_NAMES[6:][: action_dim - 6]
        features: dict[str, dict] = {
            ACTION: {"dtype": "float32", "shape": [action_dim], "names": names},
            STATE_KEY: {"dtype": "float32", "shape": [len(POSE_NAMES)], "names": list(POSE_NAMES)},
            ENV_STATE_KEY: {"dtype": "float32", "shape": [len(ENV_STATE_NAMES)], "names": ENV_STATE_NAMES},
        }
        for name in self.forces:
            features[name] = {"dtype": "float32", "shape": [420], "names": None}
        for name, key in self.videos.items():
            features[name] = {"dtype": "video", "shape": list(self.shapes[key]),
                              "names": ["height", "width", "channels"]}
        features.update({name: {"dtype": dtype, "shape": [1], "names": None} for name, dtype in INDEX_FEATURES.items()})
        return features

    def table(self, frames: dict[str, np.ndarray], episode: int, first_index: int, fps: int) -> pa.Table:
        """The episode's rows of data/*.parquet."""
        length = len(frames[ACTION])
        environment = np.concatenate([frames[PLUG_POS], frames[PLUG_QUAT], frames[SOCKET_POS]], axis=1)
        columns: dict[str, pa.Array] = {ACTION: _vector(frames[ACTION]), STATE_KEY: _vector(frames[POSE]),
                                        ENV_STATE_KEY: _vector(environment)}
        columns.update({name: _vector(flatten_force_field(frames[key])) for name, key in self.forces.items()})
        columns["timestamp"] = pa.array(np.arange(length, dtype=np.float32) / np.float32(fps))
        columns["frame_index"] = pa.array(np.arange(length, dtype=np.int64))
        columns["episode_index"] = pa.array(np.full(length, episode, dtype=np.int64))
        columns["index"] = pa.array(np.arange(first_index, first_index + length, dtype=np.int64))
        columns["task_index"] = pa.array(np.zeros(length, dtype=np.int64))
        return pa.table(columns)

    def stats(self, table: pa.Table, frames: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        """The episode's statistics per feature."""
        stats = {}
        for name in table.column_names:
            column = table.column(name).combine_chunks()
            values = (column.flatten().to_numpy().reshape(len(table), -1) if pa.types.is_fixed_size_list(column.type)
                      else column.to_numpy().reshape(-1, 1))
            stats[name] = _Stats.of(values.astype(np.float64), len(table))
        stats.update({name: _image_stats(frames[key]) for name, key in self.videos.items()})
        return stats


def export_lerobot(source: str | Path, out: str | Path, vcodec: str = "libsvtav1",
                   progress: ProgressCallback | None = None) -> ExportResult:
    """Write the collected dataset at `source` into a new folder `out` as a LeRobotDataset v3.0,
    one episode at a time (memory stays within one episode); `out` appears only complete."""
    if vcodec not in VIDEO_OPTIONS:
        raise ValueError(f"unsupported video codec {vcodec!r}; LeRobot decodes {sorted(VIDEO_OPTIONS)}")
    fps = int(DEFAULT_PHYSICS.control_hz)
    with PaperMapping(source) as mapping, staged_output(Path(out)) as root:
        features = _Features(mapping)
        data = _ParquetSeries(root, DATA_PATH, DATA_FILE_MB)
        episodes = _ParquetSeries(root, EPISODES_PATH, DATA_FILE_MB)
        videos = {name: _VideoSeries(root, name, fps, vcodec) for name in features.videos}
        totals: dict[str, _Stats] = {}
        frames_done = 0
        try:
            for index, frames in enumerate(mapping.episodes()):
                table = features.table(frames, index, frames_done, fps)
                chunk, file = data.write(table)
                row: dict[str, list] = {"episode_index": [index], "tasks": [[mapping.task]], "length": [len(table)],
                                        "data/chunk_index": [chunk], "data/file_index": [file],
                                        "dataset_from_index": [frames_done],
                                        "dataset_to_index": [frames_done + len(table)]}
                for name, key in features.videos.items():
                    row.update({k: [v] for k, v in videos[name].write_episode(frames[key]).items()})
                stats = features.stats(table, frames)
                for name, value in stats.items():
                    totals.setdefault(name, _Stats()).add(value)
                row.update(_stats_columns(stats))
                row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = (
                    [episodes.chunk_index], [episodes.file_index])
                episodes.write(pa.table(row))
                frames_done += len(table)
                if progress is not None:
                    progress(index + 1, mapping.num_episodes)
        finally:
            data.close()
            episodes.close()
            for series in videos.values():
                series.close()
        tasks_path = root / "meta" / "tasks.parquet"
        tasks_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_tasks_table(mapping.task), tasks_path)
        described = features.describe()
        for name in videos if mapping.num_episodes else ():
            described[name]["info"] = _video_info(root / VIDEO_PATH.format(video_key=name, chunk_index=0,
                                                                           file_index=0))
        (root / "meta" / "stats.json").write_text(json.dumps(
            {name: {k: v.tolist() for k, v in total.total().items()} for name, total in totals.items()}, indent=1))
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
                "total_episodes": mapping.num_episodes, "total_frames": frames_done, "total_tasks": 1,
                "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB,
                "video_files_size_in_mb": VIDEO_FILE_MB, "fps": fps,
                "splits": {"train": f"0:{mapping.num_episodes}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if features.videos else None, "features": described,
                "contactworld": {**mapping.attributes(), "not_exported": features.not_exported}}
        (root / "meta" / "info.json").write_text(json.dumps(info, indent=1))  # last: the folder is now a dataset
        return ExportResult(Path(out), mapping.num_episodes, frames_done)
