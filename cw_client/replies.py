"""The reply bodies `Client` returns, typed: one TypedDict per op (docs/protocol.md section 5).

TypedDicts, not dataclasses: a reply stays the plain dict the wire decoded (indexing,
`json.dumps` and the server's own tests keep working, and a field a newer server adds
passes through), while a type checker and an editor know every field. `NotRequired`
marks a field the server may omit; `X | None` one it sends as nil.
"""
from __future__ import annotations

from typing import Any, NotRequired, TypedDict

import numpy as np

Observation = dict[str, np.ndarray]


class ArraySpec(TypedDict):
    """One array's {shape, dtype, low, high}; low/high nil where unbounded."""

    shape: list[int]
    dtype: str
    low: float | None
    high: float | None


class Limits(TypedDict):
    max_message_bytes: int
    upload_chunk_bytes: int
    max_upload_bytes: int
    max_sessions: int
    idle_timeout_s: float
    max_request_elements: int
    max_nesting: int
    max_seeds: int
    max_pairs_per_offset: int
    max_episodes: int


class HelloReply(TypedDict):
    server: str
    server_version: str
    protocol: str
    benchmark: str
    split: str  # the split runs and jobs are scored on (cw_client.shared.vocabulary.Split: "dev", or a private "test")
    ops: list[str]
    user: str | None
    admin: bool
    authenticated: bool
    limits: Limits
    quota: dict[str, int | None]


class TaskEntry(TypedDict):
    id: str
    category: str
    description: str
    action_dim: int
    max_steps: int


class ListTasksReply(TypedDict):
    tasks: list[TaskEntry]


class OffsetEntry(TypedDict):
    offset: int
    budget: int
    pairs: int
    hard_pairs: NotRequired[int]  # in task_spec, not in benchmark_info
    contact_pairs: NotRequired[int | None]  # in task_spec: pairs the reach oracle fails (nil: unlabelled file)
    contact_slice_pairs: NotRequired[int | None]  # in task_spec: the offset's contact slice (nil: none)


class Workspace(TypedDict):
    low: list[float]
    high: list[float]


class TaskSpecReply(TypedDict):
    task: str
    action: ArraySpec
    observation: dict[str, ArraySpec]
    workspace: Workspace
    arm_force_limit: float | None  # N the arm pushes with at most at the tool; None: unlimited
    offsets: list[OffsetEntry]


class BenchmarkInfoReply(TypedDict):
    version: str
    offsets: list[int]
    tasks: dict[str, list[OffsetEntry]]


class SessionState(TypedDict):
    t: int
    done: bool
    idle_timeout_s: float


class PingReply(TypedDict):
    time: float
    session: NotRequired[SessionState]


class OpenReply(TypedDict):
    session: str
    task: str
    offset: int
    pair: int
    budget: int
    modalities: list[str]
    seed: int
    action: ArraySpec
    observation: dict[str, ArraySpec]
    idle_timeout_s: float


class ResetReply(TypedDict):
    obs: Observation
    goal_obs: Observation
    budget: int
    t: int
    episode: NotRequired[int]  # the four below in a scored run only
    episodes: NotRequired[int]
    offset: NotRequired[int]
    pair: NotRequired[int]


class PoseErrors(TypedDict):
    object_position_m: float
    object_orientation_deg: float
    ee_position_m: float
    ee_orientation_deg: float


class StepReply(TypedDict):
    obs: Observation
    t: int
    done: bool
    # A scored run sends the four below only in the step that ends an episode, and adds
    # `episode` and `episodes` to every step; a practice session sends them every step.
    success: NotRequired[bool]
    truncated: NotRequired[bool]
    errors: NotRequired[PoseErrors]
    sim_fault: NotRequired[str | None]
    episode: NotRequired[int]
    episodes: NotRequired[int]


class RunBeginReply(TypedDict):
    session: str
    job: str
    task: str
    name: str
    modalities: list[str]
    offsets: list[int]
    pairs_per_offset: int | None
    episodes: int
    split: str
    benchmark: str
    action: ArraySpec
    observation: dict[str, ArraySpec]
    idle_timeout_s: float


class CloseReply(TypedDict):
    record: dict[str, Any] | None  # the episode record (section 6); nil if never reset


class UploadBeginReply(TypedDict):
    upload: str
    chunk_bytes: int


class UploadChunkReply(TypedDict):
    upload: str
    received: int


class UploadAbortReply(TypedDict):
    upload: str
    aborted: bool


class SubmitReply(TypedDict):
    job: str
    state: str


class Progress(TypedDict):
    done: int
    total: int | None  # None until the server has planned the job
    eta_s: NotRequired[float | None]  # seconds left at this run's pace; None before one episode was timed


class JobStatusReply(TypedDict):
    job: str
    name: str
    task: str
    state: str  # queued | running | done | failed | cancelled
    progress: Progress
    submitted: str
    started: NotRequired[str | None]
    finished: NotRequired[str | None]
    message: NotRequired[str | None]
    restarts: int
    published: bool
    log_tail: list[str]


class JobResultReply(TypedDict):
    summary: dict[str, Any]  # metrics_summary.json (section 6)


class CancelReply(TypedDict):
    job: str
    state: str


class PublishReply(TypedDict):
    """`publish` and `unpublish`: whether the job is now listed for everyone."""

    job: str
    published: bool


class ResultEntry(TypedDict):
    """One entry of the results store (docs/protocol.md, `results`)."""

    job: str
    name: str
    kind: str  # cw_client.shared.vocabulary.SubmissionKind: "checkpoint" | "baseline" | "stream"
    owner: str | None
    published: bool
    task: str
    split: str
    benchmark_version: str
    offsets: list[int]
    pairs_per_offset: int | None
    pairs: dict[str, int]
    slice: str
    full: bool
    seeds: list[int]
    planner: dict[str, Any]
    episodes: int
    modalities: list[str]
    family: NotRequired[str | None]  # the ablation family it declared (batch spec), None: none
    pair_slice: NotRequired[str]  # "paper" or "contact": which slice of the benchmark's pairs
    latent_dim: NotRequired[int | None]
    parameters: NotRequired[int | None]
    checkpoint_sha256: NotRequired[str | None]
    content_hash: NotRequired[str | None]
    success_rate: float
    hard_success_rate: float | None
    contact_success_rate: NotRequired[float | None]
    success_interval: NotRequired[list[float] | None]  # [low, high]: the episode-clustered bootstrap
    per_offset: dict[str, float]
    finished: str


class ResultsReply(TypedDict):
    results: list[ResultEntry]
