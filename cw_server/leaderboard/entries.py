"""One leaderboard entry: a submission scored on one task, as plain typed numbers.

Reports read entries, never a store: whatever holds the results (job folders today, a
database later) builds `Entry` records with `Entry.from_summary`, from the metrics summary
that `cw_client.shared.metrics.summarise_episodes` made. Success counts per offset are counted
from the episode records, so confidence intervals use the real number of episodes.

An entry's *column* is what the paper's tables put in a column: a world model's modality
combination (visual modality plus tactile kind, e.g. "PointCloud+FF"). A built-in baseline,
an action-stream policy (a controller of the submitter's, which plans with no world model)
and any entry without modalities is a column of its own, named after the submission and
grouped apart from the planners (`Column.role`).

`Entry.ranking_row` is the entry as the fields `cw_client.shared.leaderboard.boards` ranks by, so
the site ranks entries with the very function `cw results` uses.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from cw_client.shared.intervals import episode_bootstrap
from cw_client.shared.leaderboard import slice_id
from cw_client.shared.modalities import (
    FINGERS,
    FRONT,
    POINTCLOUD,
    WRIST,
    tactile_depth_key,
    tactile_force_field_key,
    tactile_rgb_key,
)
from cw_client.shared.vocabulary import Split, SubmissionKind, submission_kind
from cw_server.data.pairs import PAPER_SLICE  # summaries from before slices: all played the paper's

VISUAL_LABELS = {WRIST: "Wrist", FRONT: "Front", POINTCLOUD: "PointCloud"}
TACTILE_LABELS = {"depth": "+Depth", "rgb": "+RGB", "force_field": "+FF"}
ONLY = "Only"
MODEL, BASELINE, POLICY = "world model", "baseline", "policy"  # Column.role
_TACTILE_KEYS = {kind: make for kind, make in (("depth", tactile_depth_key), ("rgb", tactile_rgb_key),
                                               ("force_field", tactile_force_field_key))}


@dataclass(frozen=True)
class OffsetResult:
    """One goal offset of an entry: episodes played (pairs x seeds), how many succeeded, and
    the summary's metrics cell for the offset (means and stds over seeds)."""

    offset: int
    episodes: int
    successes: int
    metrics: dict[str, Any]

    @property
    def success_rate(self) -> float:
        return float(self.metrics["success_rate"]["mean"])


@dataclass(frozen=True)
class Column:
    """A table column: its label and where it sorts (the paper's 12 combinations first, in
    the paper's order, then other combinations, then named baselines, then policies)."""

    label: str
    order: tuple[int, int, int, str]
    visual: str | None = None  # the visual modality, None for a named column
    tactile: str | None = None  # "depth" | "rgb" | "force_field", None for vision only or a named column
    role: str = MODEL  # MODEL (plans with a world model), BASELINE or POLICY


@dataclass(frozen=True)
class Entry:
    """A submission scored on one task: what was played and what it scored."""

    id: str  # unique among entries (a job id)
    submission: str  # the name it was submitted under
    kind: str  # a SubmissionKind (cw_client.shared.vocabulary): checkpoint | baseline | stream
    modalities: tuple[str, ...]
    task: str
    split: str
    benchmark_version: str
    offsets: tuple[int, ...]
    pairs: dict[int, tuple[int, ...]]  # offset -> the pairs played (wire indices)
    per_offset: dict[int, OffsetResult]
    success_rate: float  # averaged over offsets with equal weight (the paper's headline)
    seeds: tuple[int, ...]
    provenance: dict[str, Any] = field(default_factory=dict)
    episodes: tuple[dict, ...] = ()
    finished: str | None = None
    contact_success_rate: float | None = None  # on the pairs the reach oracle fails (None: unlabelled pairs)
    hard_success_rate: float | None = None  # the second ranking key, as `cw results` ranks
    pair_slice: str = PAPER_SLICE  # which slice of the benchmark's pairs was played
    full: bool = False  # every pair of every offset of its task and split (the store's `full`)
    family: str | None = None  # the ablation family it declared, the only entries a tactile gain compares

    @cached_property
    def success_interval(self) -> tuple[float, float] | None:
        """95 % episode-clustered bootstrap interval of `success_rate` from the episode
        records (cw_client.shared.intervals); None for records without their episode."""
        return episode_bootstrap(self.episodes) if self.episodes else None

    @property
    def pairs_per_offset(self) -> int:
        """Pairs played at each offset (the smallest, should the offsets differ)."""
        return min(len(p) for p in self.pairs.values())

    @property
    def slice_id(self) -> str:
        """Which pairs it played, named as the store names them (cw_client.shared.leaderboard.slice_id)."""
        return slice_id(self.pairs)

    @property
    def is_policy(self) -> bool:
        """An action-stream policy: scored on episodes its own controller played, no planner."""
        return self.kind == SubmissionKind.STREAM

    @property
    def column(self) -> Column:
        """A built-in baseline or a policy is a column of its own whatever it observes (the
        centroid servo sees the point cloud but is no PointCloud world model)."""
        if self.is_policy:
            return Column(f"{self.submission} (policy)", (3, 0, 0, self.submission), role=POLICY)
        if self.kind == SubmissionKind.BASELINE:
            return Column(self.submission, (2, 0, 0, self.submission), role=BASELINE)
        return column_of(self.modalities, self.submission)

    def ranking_row(self) -> dict[str, Any]:
        """The entry as a results row of the fields `cw_client.shared.leaderboard.boards` groups and
        ranks by (the store's own rows carry the same values)."""
        return {"job": self.id, "name": self.submission, "kind": self.kind, "task": self.task, "split": self.split,
                "benchmark_version": self.benchmark_version, "slice": self.slice_id, "full": self.full,
                "offsets": list(self.offsets), "pairs": {str(o): len(v) for o, v in self.pairs.items()},
                "pair_slice": self.pair_slice, "success_rate": self.success_rate,
                "hard_success_rate": self.hard_success_rate, "finished": self.finished}

    @classmethod
    def from_summary(cls, summary: dict, *, entry_id: str, modalities: Sequence[str], kind: str | None = None,
                     provenance: dict | None = None, finished: str | None = None,
                     episodes: Sequence[dict] | None = None, full: bool = False,
                     family: str | None = None) -> Entry:
        """An entry from a metrics summary (docs/protocol.md, section 6). `episodes` default
        to the summary's own; `provenance` is added to the summary's (job id, owner, ...);
        `full` and `family` are what the store records of the job and its submission; a
        practice summary's older kind "action_stream" reads as a stream."""
        records = tuple(summary["episodes"] if episodes is None else episodes)
        benchmark = summary["benchmark"]
        offsets = tuple(int(o) for o in benchmark["offsets"])
        per_offset = {}
        for offset in offsets:
            played = [r for r in records if int(r["offset"]) == offset]
            if not played:
                raise ValueError(f"entry {entry_id}: no episode records at offset {offset}")
            per_offset[offset] = OffsetResult(offset, len(played), sum(bool(r["success"]) for r in played),
                                              summary["per_offset"][str(offset)])
        pairs = {int(o): tuple(int(i) for i in v) for o, v in benchmark["pairs"].items()}
        return cls(
            id=entry_id, submission=str(summary["submission"]["name"]),
            kind=submission_kind(kind or summary["submission"]["kind"]), modalities=tuple(modalities),
            task=benchmark["task"],
            split=str(benchmark.get("split", Split.DEV)), benchmark_version=str(benchmark["version"]),
            offsets=offsets, pairs=pairs, per_offset=per_offset,
            success_rate=float(summary["overall"]["success_rate"]["mean"]),
            contact_success_rate=(summary["overall"].get("contact_success_rate") or {}).get("mean"),
            hard_success_rate=(summary["overall"].get("hard_success_rate") or {}).get("mean"),
            pair_slice=str(benchmark.get("pair_slice", PAPER_SLICE)), full=full, family=family,
            seeds=tuple(int(s) for s in summary["seeds"]),
            provenance={"submission": summary["submission"], "planner": summary.get("planner"),
                        **summary.get("provenance", {}), **(provenance or {})},
            episodes=records, finished=finished)


def tactile_of(key: str) -> tuple[str, str] | None:
    """(tactile kind, finger) of a tactile observation key, None for any other key."""
    for kind, make in _TACTILE_KEYS.items():
        for finger in FINGERS:
            if make(finger) == key:
                return kind, finger
    return None


def column_of(modalities: Sequence[str], name: str) -> Column:
    """The table column of a world model with these modalities (its name when it sees no
    camera)."""
    visual = [m for m in modalities if m in VISUAL_LABELS]
    tactile = [t for t in (tactile_of(m) for m in modalities) if t is not None]
    if not visual:  # a world model that sees no camera: among the other combinations, named after itself
        return Column(name, (1, 1, 0, name))
    kinds = sorted({kind for kind, _ in tactile})
    fingers = sorted({finger for _, finger in tactile})
    if len(visual) == 1 and len(kinds) <= 1 and fingers in ([], ["right"]):
        kind = kinds[0] if kinds else None
        label = VISUAL_LABELS[visual[0]] + (TACTILE_LABELS[kind] if kind else " " + ONLY)
        order = (0, list(VISUAL_LABELS).index(visual[0]), list(TACTILE_LABELS).index(kind) + 1 if kind else 0, label)
        return Column(label, order, visual[0], kind)
    label = "+".join(VISUAL_LABELS[v] for v in visual) + "".join(TACTILE_LABELS[k] for k in kinds)
    if fingers and fingers != ["right"]:
        label += "(" + ",".join(f[0].upper() for f in fingers) + ")"
    return Column(label, (1, 0, 0, label))
