"""What `cw-server batch SPEC.toml` scores: submissions x tasks, on one slice and seeds.

The format (every key, its type and default, an example) is docs/batch_spec.md, whose
tables tests/eval/test_batch_spec_doc.py checks against TOP_LEVEL, CHECKPOINT_KEYS and
the defaults loaded here. Unknown keys are errors (a misspelt `pairs_per_ofset` must not
silently mean "all pairs"), and every value is checked here, before anything is played.
Stdlib only (tomllib).
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cw_client.shared.vocabulary import SPLITS, Split
from cw_server.data.pairs import (
    BENCHMARK_DIR,
    MANIFEST_PATH,
    OFFSETS,
    PAIR_SLICES,
    PAPER_SLICE,
    read_manifest,
    split_of,
)
from cw_server.eval.baselines import BASELINES
from cw_server.eval.spec import EvaluationSpec
from cw_server.paths import MissingAssetError
from cw_server.planning.precision import ROLLOUT_PRECISIONS

TOP_LEVEL = {"name", "tasks", "offsets", "pairs_per_offset", "pair_slice",
             "seeds", "split", "benchmark", "envs", "threads", "publish", "owner",
             "baselines", "checkpoints"}
CHECKPOINT_KEYS = {"path", "name", "tasks", "rollout_precision", "family"}


class BatchSpecError(ValueError):
    """A batch spec that cannot be run as written."""


@dataclass(frozen=True)
class CheckpointEntry:
    path: Path
    name: str
    tasks: tuple[str, ...] | None = None  # None: the checkpoint's own task, else the batch's
    rollout_precision: str = "float32"
    family: str | None = None  # the ablation family it declares


@dataclass(frozen=True)
class BatchSpec:
    name: str
    tasks: tuple[str, ...]
    offsets: tuple[int, ...] = OFFSETS
    pairs_per_offset: int | None = None
    pair_slice: str = PAPER_SLICE
    seeds: tuple[int, ...] = (0,)
    split: str = Split.DEV
    benchmark: Path | None = None  # the pair folder (absolute); None: the shipped dev split
    envs: int = 4
    threads: int = 2
    publish: bool = True
    owner: str | None = None
    baselines: tuple[str, ...] = ()
    checkpoints: tuple[CheckpointEntry, ...] = ()

    @property
    def directory(self) -> Path:
        return BENCHMARK_DIR if self.benchmark is None else self.benchmark

    def manifest(self) -> dict:
        return read_manifest(self.directory / MANIFEST_PATH.name)

    def evaluation(self, task: str, *, name: str, rollout_precision: str = "float32") -> EvaluationSpec:
        """The evaluation of one submission on one task (validated by EvaluationSpec)."""
        return EvaluationSpec(task=task, offsets=self.offsets, pairs_per_offset=self.pairs_per_offset,
                              pair_slice=self.pair_slice, seeds=self.seeds, envs=self.envs, threads=self.threads,
                              rollout_precision=rollout_precision, name=name,
                              benchmark=None if self.benchmark is None else str(self.benchmark))


def _type(value: Any, kind: type | tuple[type, ...], what: str) -> Any:
    if not isinstance(value, kind) or isinstance(value, bool) and kind is int:
        raise BatchSpecError(f"{what} must be {getattr(kind, '__name__', kind)}; got {value!r:.80}")
    return value


def _ints(value: Any, what: str) -> tuple[int, ...]:
    _type(value, list, what)
    return tuple(_type(v, int, f"each of {what}") for v in value)


def _names(value: Any, known: list[str], what: str) -> tuple[str, ...]:
    if value == "all":
        return tuple(known)
    names = tuple(_type(v, str, f"each of {what}") for v in _type(value, list, what))
    unknown = [n for n in names if n not in known]
    if unknown or len(set(names)) != len(names):
        raise BatchSpecError(f"{what} must be distinct names of {known} (or \"all\"); got {list(names)}")
    return names


def _checkpoint(table: Any, folder: Path, tasks: list[str], index: int) -> CheckpointEntry:
    where = f"checkpoints[{index}]"
    _type(table, dict, where)
    unknown = set(table) - CHECKPOINT_KEYS
    if unknown:
        raise BatchSpecError(f"{where} does not take {sorted(unknown)}; its keys are {sorted(CHECKPOINT_KEYS)}")
    if "path" not in table or "name" not in table:
        raise BatchSpecError(f"{where} needs a path and a name")
    path = Path(_type(table["path"], str, f"{where}.path"))
    precision = _type(table.get("rollout_precision", "float32"), str, f"{where}.rollout_precision")
    if precision not in ROLLOUT_PRECISIONS:
        raise BatchSpecError(f"{where}.rollout_precision must be one of {ROLLOUT_PRECISIONS}")
    family = None if table.get("family") is None else _type(table["family"], str, f"{where}.family")
    if family == "":
        raise BatchSpecError(f"{where}.family must be a non-empty name")
    return CheckpointEntry(path=path if path.is_absolute() else folder / path,
                           name=_type(table["name"], str, f"{where}.name"),
                           tasks=None if "tasks" not in table else _names(table["tasks"], tasks, f"{where}.tasks"),
                           rollout_precision=precision, family=family)


def _pairs_folder(data: dict, spec_folder: Path, override: Path | None) -> tuple[Path | None, dict, str]:
    """(the pair folder, absolute, None for the shipped one; its manifest; the split scored
    on): the split is the folder's own, and a `split` the spec names must be it."""
    named = override or (spec_folder / _type(data["benchmark"], str, "benchmark") if "benchmark" in data else None)
    folder = None if named is None else named.resolve()
    try:
        manifest = read_manifest((folder or BENCHMARK_DIR) / MANIFEST_PATH.name)
    except MissingAssetError as error:
        raise BatchSpecError(str(error)) from None
    found = split_of(manifest)
    split = _type(data.get("split", found), str, "split")
    if split not in SPLITS:
        raise BatchSpecError(f"split must be one of {list(SPLITS)}; got {split!r}")
    if split != found:
        if folder is None:
            raise BatchSpecError(f"split {split!r} is scored on its own pairs, not the shipped {found} split: give "
                                 f"their folder with benchmark = \"DIR\" in the spec or --benchmark DIR")
        raise BatchSpecError(f"split {split!r} asked for, but the pairs in {folder} are the {found} split")
    return folder, manifest, split


def load_batch_spec(path: str | Path, *, benchmark: Path | None = None) -> BatchSpec:
    """The spec in the TOML file at `path`; BatchSpecError for anything malformed.
    `benchmark` (a command line's --benchmark) replaces the spec's own pair folder."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise BatchSpecError(f"{path} is not valid TOML: {error}") from None
    unknown = set(data) - TOP_LEVEL
    if unknown:
        raise BatchSpecError(f"{path} has unknown keys {sorted(unknown)}; known: {sorted(TOP_LEVEL)}")
    if "name" not in data or "tasks" not in data:
        raise BatchSpecError(f"{path} needs a name and tasks")
    folder, manifest, split = _pairs_folder(data, path.parent, benchmark)
    known_tasks = sorted(manifest["tasks"])
    pairs = data.get("pairs_per_offset")
    pair_slice = _type(data.get("pair_slice", PAPER_SLICE), str, "pair_slice")
    if pair_slice not in PAIR_SLICES:
        raise BatchSpecError(f"pair_slice must be one of {list(PAIR_SLICES)}; got {pair_slice!r}")
    spec = BatchSpec(
        name=_type(data["name"], str, "name"), tasks=_names(data["tasks"], known_tasks, "tasks"),
        offsets=_ints(data.get("offsets", list(OFFSETS)), "offsets"),
        pairs_per_offset=None if pairs is None else _type(pairs, int, "pairs_per_offset"), pair_slice=pair_slice,
        seeds=_ints(data.get("seeds", [0]), "seeds"), split=split, benchmark=folder,
        envs=_type(data.get("envs", 4), int, "envs"),
        threads=_type(data.get("threads", 2), int, "threads"),
        publish=_type(data.get("publish", True), bool, "publish"),
        owner=None if data.get("owner") is None else _type(data["owner"], str, "owner"),
        baselines=_names(data.get("baselines", []), list(BASELINES), "baselines"),
        checkpoints=tuple(_checkpoint(t, path.parent, known_tasks, i)
                          for i, t in enumerate(_type(data.get("checkpoints", []), list, "checkpoints"))))
    if not spec.tasks:
        raise BatchSpecError(f"{path} names no tasks")
    if not spec.baselines and not spec.checkpoints:
        raise BatchSpecError(f"{path} names no baselines and no checkpoints: nothing to score")
    names = list(spec.baselines) + [c.name for c in spec.checkpoints]
    if len(set(names)) != len(names):
        raise BatchSpecError(f"submission names must be distinct within a batch; got {names}")
    try:
        spec.evaluation(spec.tasks[0], name=spec.name)  # offsets, pairs, seeds, envs, threads
    except ValueError as error:
        raise BatchSpecError(f"{path}: {error}") from None
    return spec
