"""What the server can tell without simulating: tasks, specs and the benchmark's shape.

Built once at start-up from the task registry and the pairs manifest; the answers to
`list_tasks`, `task_spec` and `benchmark_info` never contain initial or goal states (nor,
for a private test split, anything but its version, split name and pair counts).
"""
from __future__ import annotations

from functools import cached_property
from pathlib import Path

from cw_client.shared.errors import InvalidArgument, NotFound
from cw_client.shared.modalities import (
    ACTION_SPEC,
    ALL_MODALITIES,
    DEFAULT_MODALITIES,
    MODALITY_SPECS,
    validate_modalities,
)
from cw_server.data.difficulty import task_contact_pairs, task_contact_slice, task_hard_pairs
from cw_server.data.pairs import BENCHMARK_DIR, BUDGETS, MANIFEST_PATH, OFFSETS, read_manifest, split_of
from cw_server.service.limits import brief
from cw_server.tasks.registry import TASKS, make_task


def observation_spec(modalities: tuple[str, ...]) -> dict:
    """{key: {shape, dtype, low, high}} (`ModalitySpec.describe`): images are 0..255, metres
    and newtons unbounded (nil)."""
    return {key: MODALITY_SPECS[key].describe() for key in modalities}


def check_modalities(value) -> tuple[str, ...]:
    if value is None:
        return DEFAULT_MODALITIES
    if not isinstance(value, list) or not value or not all(isinstance(k, str) for k in value):
        raise InvalidArgument(f"modalities must be a non-empty list of observation keys; got {brief(value)}")
    try:
        return validate_modalities(value)
    except ValueError as error:
        raise InvalidArgument(str(error)) from None


class Catalogue:
    """Task and benchmark facts of the pairs in `directory`, validated lookups with typed errors."""

    def __init__(self, directory: Path = BENCHMARK_DIR) -> None:
        self.directory = Path(directory)

    @cached_property
    def manifest(self) -> dict:
        return read_manifest(self.directory / MANIFEST_PATH.name)

    @property
    def split(self) -> str:
        return split_of(self.manifest)

    @cached_property
    def specs(self) -> dict:
        return {task_id: make_task(task_id).spec for task_id in TASKS}

    @property
    def benchmark_version(self) -> str:
        return self.manifest["benchmark_version"]

    def task(self, value) -> str:
        if not isinstance(value, str):
            raise InvalidArgument(f"task must be a task id string; got {type(value).__name__}")
        if value not in self.specs:
            raise NotFound(f"no task {brief(value)}; known: {sorted(self.specs)}")
        return value

    def scored_task(self, value) -> str:
        """`task` checked, and checked to have pairs in this benchmark (a test split may hold
        only some tasks)."""
        task = self.task(value)
        if task not in self.manifest["tasks"]:
            raise NotFound(f"the {self.split} split ({self.benchmark_version}) has no pairs for task {task!r}; "
                           f"it has {sorted(self.manifest['tasks'])}")
        return task

    def offsets(self, task: str) -> list[dict]:
        """Offsets with budgets and pair counts; none for a task the benchmark has no pairs for."""
        if task not in self.manifest["tasks"]:
            return []
        counts = self.manifest["tasks"][task]["pairs_per_offset"]
        return [{"offset": o, "budget": BUDGETS[o], "pairs": int(counts[str(o)])} for o in OFFSETS]

    def pair(self, task: str, offset, pair) -> tuple[int, int]:
        """(offset, pair index) checked against the benchmark's counts."""
        if not isinstance(offset, int) or isinstance(offset, bool) or offset not in OFFSETS:
            raise InvalidArgument(f"offset must be one of {list(OFFSETS)}; got {brief(offset)}")
        count = int(self.manifest["tasks"][self.scored_task(task)]["pairs_per_offset"][str(offset)])
        if not isinstance(pair, int) or isinstance(pair, bool) or not 0 <= pair < count:
            raise InvalidArgument(f"pair must be an int in [0, {count}); got {brief(pair)}")
        return offset, pair

    def action_spec(self, task: str) -> dict:
        return ACTION_SPEC.describe(self.specs[task].action_dim)

    def list_tasks(self) -> dict:
        return {"tasks": [{"id": s.task_id, "category": s.category, "description": s.randomisation,
                           "action_dim": s.action_dim, "max_steps": s.max_episode_steps}
                          for s in self.specs.values()]}

    def task_spec(self, body: dict) -> dict:
        """The task's action, observation, workspace, arm force limit and offsets (with their
        hard pairs, their pairs labelled contact and the size of their contact slice; both nil
        for pair files from before the label)."""
        task = self.task(body.get("task"))
        modalities = ALL_MODALITIES if body.get("modalities") is None else check_modalities(body["modalities"])
        spec = self.specs[task]
        workspace = spec.workspace
        hard = task_hard_pairs(task, self.directory)
        contact, contact_slice = task_contact_pairs(task, self.directory), task_contact_slice(task, self.directory)

        def counts(entry: dict) -> dict:
            if hard is None:  # the manifest lists the task but its pair file is gone: a broken install
                raise RuntimeError(f"the pair file of {task!r} is missing from {self.directory}")
            key = str(entry["offset"])
            return {**entry, "hard_pairs": hard[key], "contact_pairs": None if contact is None else contact[key],
                    "contact_slice_pairs": None if contact_slice is None else contact_slice[key]}

        return {"task": task, "action": self.action_spec(task), "observation": observation_spec(tuple(modalities)),
                "workspace": {"low": list(workspace.low), "high": list(workspace.high)},
                "arm_force_limit": spec.arm_force_limit,
                "offsets": [counts(entry) for entry in self.offsets(task)]}

    def benchmark_info(self) -> dict:
        return {"version": self.benchmark_version, "split": self.split, "offsets": list(OFFSETS),
                "tasks": {task: self.offsets(task) for task in self.specs if task in self.manifest["tasks"]}}
