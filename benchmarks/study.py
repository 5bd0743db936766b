"""The reference suite (issue 24): world models of several observations on one task per
category, trained at one declared scale and scored beside every baseline on the same pairs.

    python benchmarks/study.py benchmarks/study.toml [--stage collect|train|score|predict|all] [--jobs N] [--dry-run]
    python benchmarks/study.py benchmarks/study.toml --stage score --trained-only   # partial results
    python benchmarks/study_report.py benchmarks/study.toml                           # the tables

The study costs CPU-hours, and a session's processes end when it stops, so this driver
keeps no state of its own: every stage is a project command that resumes by itself
(`cw-server collect` appends the missing episodes, `cw-server train` continues from its
last checkpoint, `cw-server batch` skips finished jobs), and what is done is read back from
their outputs. Stop it at any moment and run the same command again. `--dry-run` prints the
commands and what each cell has done so far, and runs nothing. `--jobs N` runs up to N
collections or trainings at once (each on the threads its settings give it).

Stages, in order (a stage whose inputs are missing waits for the earlier one):
  collect  one demonstration dataset per task, holding every observation the task's cells
           train on (the paper's demonstration counts by default);
  train    one run folder per cell (task x observation x seed), the same training settings
           (the spec's [train] table, checked against `cw-server train`'s own options before
           anything runs) for every cell;
  score    one `cw-server batch` per pair slice: every trained cell's final checkpoint on its
           task and every built-in baseline on the same pairs, into one results store, each
           task's cells declared one ablation family (so the leaderboard reports the tactile
           gain between cells that differ only in their observations). The models play
           first (the same batch with no baselines: the same job ids), then the baselines;
           `[score] baseline_tasks = "all"` plays the baselines on every task of the
           benchmark, not only the study's, so that the store is the whole dev split's
           leaderboard (issue 23);
  predict  latent rollout error (`cw-server prediction-error`) of every trained cell on a
           held-out dataset of its task (`[predict]`: episodes, horizon, stride), collected
           from the held-out partition, one JSON file per cell under prediction/;
  ship     (only when named: it writes into the repository) every cell scored on all of
           its task's pairs of every slice, copied into the repository as a leaderboard
           reference entry (`ship_to`, default assets/reference/suite): its checkpoint (at
           most 4 MB: the wheel carries it), `score_SLICE.json` per slice (the store's
           summary and its episode records, the actions left out) and `train_command.txt`
           (the `cw-server train` command that made it), and the suite's README index;
           refused, with nothing written, for a checkpoint over the size bound.
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from cw_server.cli.train import add_arguments as add_train_arguments
from cw_server.data.pairs import PAIR_SLICES
from cw_server.tasks.registry import TASKS

STAGES = ("collect", "train", "score", "predict", "ship")
SPEC_KEYS = {"root", "tasks", "observations", "seeds", "extra_cells", "train", "score", "predict", "ship_to"}
SHIP_LIMIT_BYTES = 4 * 1024 * 1024  # per shipped checkpoint (issue 24): the wheel carries every one
CHECKPOINT_FILES = ("config.json", "model.safetensors")
SCORE_KEYS = {"slices", "baselines", "baseline_tasks", "envs", "threads", "seeds", "pairs_per_offset"}
PREDICT_DEFAULTS = {"episodes": 10, "horizon": 12, "stride": 4}
RUN_TRAIN_KEYS = {"data", "modalities", "out", "seed"}  # set per cell by the driver, not by [train]


class StudyError(ValueError):
    """A study spec that cannot be run as written (checked before anything runs)."""


@dataclass(frozen=True)
class Cell:
    task: str
    modalities: str  # comma-separated observation keys, as `cw-server train --modalities`
    seed: int

    @property
    def name(self) -> str:
        return f"{self.task}__{self.modalities.replace(',', '+')}__s{self.seed}"


@dataclass(frozen=True)
class Study:
    root: Path
    demonstrations: dict[str, int]  # task -> episodes to collect
    cells: tuple[Cell, ...]
    train: dict[str, object]
    score: dict[str, object]
    predict: dict[str, int]
    ship_to: Path

    def data(self, task: str) -> Path:
        return self.root / "data" / task

    def heldout(self, task: str) -> Path:
        """The held-out demonstrations the rollout errors are measured on (never trained on)."""
        return self.root / "heldout" / task

    def prediction(self, cell: Cell) -> Path:
        return self.root / "prediction" / f"{cell.name}.json"

    def run(self, cell: Cell) -> Path:
        return self.root / "runs" / cell.name

    def final_checkpoint(self, cell: Cell) -> Path:
        """Where `cw-server train` writes the checkpoint of the run's last step."""
        return self.run(cell) / "checkpoints" / f"step_{int(self.train['steps']):07d}"


def _flags(table: dict[str, object]) -> list[str]:
    """A TOML table as command-line options: key_name = v -> --key-name v (true -> the bare flag)."""
    flags: list[str] = []
    for key, value in table.items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            flags.append(flag)
        elif isinstance(value, list):
            flags += [flag, ",".join(str(v) for v in value)]
        elif value is not False:
            flags += [flag, str(value)]
    return flags


def load_study(path: Path) -> Study:
    """The spec at `path`, every value checked (a typo must not surface hours later)."""
    spec = tomllib.loads(path.read_text())
    unknown = set(spec) - SPEC_KEYS
    if unknown:
        raise StudyError(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(SPEC_KEYS)}")
    demonstrations = dict(spec["tasks"])
    for task, count in demonstrations.items():
        if task not in TASKS:
            raise StudyError(f"{path}: no task {task!r}; tasks: {sorted(TASKS)}")
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise StudyError(f"{path}: [tasks] {task} must be a number of demonstrations; got {count!r}")
    seeds = [int(seed) for seed in spec.get("seeds", [0])]
    cells = [Cell(task, str(obs), seed) for task in demonstrations for obs in spec["observations"] for seed in seeds]
    for extra in spec.get("extra_cells", []):
        cell = Cell(str(extra["task"]), str(extra["modalities"]), int(extra["seed"]))
        if cell.task not in demonstrations:
            raise StudyError(f"{path}: extra cell {cell.name} is on a task the study does not collect")
        if cell not in cells:
            cells.append(cell)
    train = dict(spec.get("train", {}))
    if "steps" not in train:
        raise StudyError(f"{path}: [train] must declare steps (the same budget for every cell)")
    clash = RUN_TRAIN_KEYS & set(train)
    if clash:
        raise StudyError(f"{path}: [train] may not set {sorted(clash)}: the driver sets them per cell")
    score = dict(spec.get("score", {}))
    unknown = set(score) - SCORE_KEYS
    if unknown:
        raise StudyError(f"{path}: unknown [score] keys {sorted(unknown)}; known: {sorted(SCORE_KEYS)}")
    for pair_slice in score.get("slices", ["paper"]):
        if pair_slice not in PAIR_SLICES:
            raise StudyError(f"{path}: no pair slice {pair_slice!r}; slices: {list(PAIR_SLICES)}")
    if score.get("baseline_tasks", "study") not in ("study", "all"):
        raise StudyError(f"{path}: [score] baseline_tasks must be \"study\" or \"all\"; "
                         f"got {score['baseline_tasks']!r}")
    predict = {**PREDICT_DEFAULTS, **spec.get("predict", {})}
    unknown = set(predict) - set(PREDICT_DEFAULTS)
    if unknown:
        raise StudyError(f"{path}: unknown [predict] keys {sorted(unknown)}; known: {sorted(PREDICT_DEFAULTS)}")
    if any(not isinstance(v, int) or isinstance(v, bool) or v < 1 for v in predict.values()):
        raise StudyError(f"{path}: [predict] values must be positive integers; got {predict}")
    study = Study((path.parent / spec.get("root", "study")).resolve(), demonstrations, tuple(cells), train, score,
                  predict, (path.parent / spec.get("ship_to", "../assets/reference/suite")).resolve())
    for cell in study.cells:  # `cw-server train`'s own parser judges every cell's options now
        parser = argparse.ArgumentParser(prog="cw-server train", exit_on_error=False)
        add_train_arguments(parser)
        try:
            parser.parse_args(train_arguments(study, cell))
        except (argparse.ArgumentError, SystemExit) as error:
            raise StudyError(f"{path}: cell {cell.name}: cw-server train refuses its options: {error}") from None
    return study


def observations_of(study: Study, task: str) -> str:
    """Every observation key the task's cells read, for its one dataset."""
    keys = dict.fromkeys(key for cell in study.cells if cell.task == task for key in cell.modalities.split(","))
    return ",".join(keys)


def train_arguments(study: Study, cell: Cell) -> list[str]:
    return ["--data", str(study.data(cell.task)), "--modalities", cell.modalities, "--out", str(study.run(cell)),
            "--seed", str(cell.seed), *_flags(study.train)]


def batch_spec(study: Study, pair_slice: str, *, with_baselines: bool = True) -> str:
    """The TOML of one `cw-server batch` over the study's trained cells and the baselines
    (none with `with_baselines=False`: the same batch name, hence the same job ids, so the
    full spec later resumes those jobs and adds the baselines')."""
    score = study.score
    tasks = '"all"' if score.get("baseline_tasks") == "all" else repr(list(study.demonstrations)).replace("'", '"')
    baselines = score.get("baselines", "all") if with_baselines else []
    lines = [f'name = "study-{pair_slice}"', f"tasks = {tasks}",
             f'pair_slice = "{pair_slice}"', f"seeds = {list(score.get('seeds', [0]))}",
             f"envs = {int(score.get('envs', 2))}", f"threads = {int(score.get('threads', 1))}",
             *([f"pairs_per_offset = {int(score['pairs_per_offset'])}"] if "pairs_per_offset" in score else []),
             'baselines = "all"' if baselines == "all" else "baselines = " + repr(list(baselines)).replace("'", '"')]
    for cell in study.cells:
        lines += ["", "[[checkpoints]]", f'path = "{study.final_checkpoint(cell)}"', f'name = "{cell.name}"',
                  f'tasks = ["{cell.task}"]', f'family = "study-{cell.task}-s{cell.seed}"']
    return "\n".join(lines) + "\n"


def _cw_server() -> list[str]:
    return [sys.executable, "-m", "cw_server.cli.main"]


def _run_all(commands: list[list[str]], jobs: int, dry_run: bool) -> None:
    """Run the commands, up to `jobs` at a time; the first failure stops the stage once the
    running ones have ended (each resumes from its own outputs next time)."""
    for command in commands:
        print("$ " + shlex.join(command), flush=True)
    if dry_run:
        return
    pending, running, failed = list(commands), [], []
    while pending or running:
        while pending and len(running) < jobs and not failed:
            running.append(subprocess.Popen(pending.pop(0)))
        finished = running.pop(0)
        if finished.wait() != 0:
            failed.append(finished)
        if failed and not running:
            raise subprocess.CalledProcessError(failed[0].returncode, failed[0].args)


def collect(study: Study, jobs: int, dry_run: bool) -> None:
    _run_all([[*_cw_server(), "collect", "--task", task, "--episodes", str(episodes),
               "--modalities", observations_of(study, task), "--out", str(study.data(task)), "--quiet"]
              for task, episodes in study.demonstrations.items()], jobs, dry_run)


def train(study: Study, jobs: int, dry_run: bool) -> None:
    commands = []
    for cell in study.cells:
        if study.final_checkpoint(cell).exists():
            print(f"{cell.name}: trained")
        else:
            commands.append([*_cw_server(), "train", *train_arguments(study, cell)])
    _run_all(commands, jobs, dry_run)


def score(study: Study, jobs: int, dry_run: bool, trained_only: bool = False) -> None:
    """One batch per slice, in turn (a batch spreads its own work over `envs` environments).
    `trained_only` scores the cells trained so far, and the baselines only on their tasks
    (a study in progress: the same batch adds the others once they are trained, its
    finished jobs are kept)."""
    missing = [cell.name for cell in study.cells if not study.final_checkpoint(cell).exists()]
    if missing and not dry_run and not trained_only:
        raise StudyError(f"not trained yet: {missing}; run --stage train first (or score --trained-only)")
    if missing and trained_only:
        print(f"scoring the trained cells; not trained yet: {', '.join(missing)}")
        cells = tuple(c for c in study.cells if c.name not in missing)
        if not cells:
            print("no cell is trained yet: nothing to score")
            return
        study = replace(study, cells=cells, demonstrations={task: count for task, count in study.demonstrations.items()
                                                            if any(c.task == task for c in cells)})
    slices = study.score.get("slices", ["paper"])
    for with_baselines in (False, True):  # every slice's models first, then the baselines
        for pair_slice in slices:
            spec = study.root / f"batch_{pair_slice}{'' if with_baselines else '_models'}.toml"
            if not dry_run:
                spec.parent.mkdir(parents=True, exist_ok=True)
                spec.write_text(batch_spec(study, pair_slice, with_baselines=with_baselines))
            _run_all([[*_cw_server(), "batch", str(spec), "--state-dir", str(study.root / "state")]], 1, dry_run)


def predict(study: Study, jobs: int, dry_run: bool) -> None:
    """Held-out demonstrations of every task with a trained cell, then each trained cell's
    rollout errors on them; a cell whose JSON exists is done. The JSON is written beside
    and renamed into place, so a stop never leaves a partial file that reads as done."""
    trained = [cell for cell in study.cells if study.final_checkpoint(cell).exists()]
    tasks = dict.fromkeys(cell.task for cell in trained)
    _run_all([[*_cw_server(), "collect", "--task", task, "--episodes", str(study.predict["episodes"]),
               "--partition", "heldout", "--modalities", observations_of(study, task),
               "--out", str(study.heldout(task)), "--quiet"] for task in tasks], jobs, dry_run)
    for cell in trained:
        target = study.prediction(cell)
        if target.exists():
            print(f"{cell.name}: rollout errors measured")
            continue
        command = [*_cw_server(), "prediction-error", str(study.final_checkpoint(cell)),
                   "--data", str(study.heldout(cell.task)), "--json",
                   *(f"--{key}={value}" for key, value in study.predict.items())]
        print("$ " + shlex.join(command), flush=True)
        if dry_run:
            continue
        result = subprocess.run(command, stdout=subprocess.PIPE, text=True, check=True)
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_suffix(".partial")
        partial.write_text(result.stdout)
        partial.replace(target)


def _scored_slices(study: Study, cell: Cell) -> dict[str, dict] | None:
    """slice -> the store's summary of the cell's job on it, episodes included (actions left
    out); None unless every slice of the study is finished on every pair the study plays
    (all of them, unless its [score] declares pairs_per_offset)."""
    from cw_server.eval.store import ResultStore  # the server's store: only when shipping

    found: dict[str, dict] = {}
    played = study.score.get("pairs_per_offset")  # None: every pair of the slice (the store's `full`
    with ResultStore.in_state_dir(study.root / "state") as store:  # is the paper slice's alone)
        for row in store.entries():
            if row["name"] == cell.name and row["task"] == cell.task:
                summary = store.summary(row["job"])
                if summary is not None and summary["benchmark"].get("pairs_per_offset") == played:
                    episodes = [{k: v for k, v in e.items() if k != "actions"} for e in store.episodes(row["job"])]
                    found[str(summary.get("benchmark", {}).get("pair_slice", "paper"))] = {**summary,
                                                                                          "episodes": episodes}
    wanted = list(study.score.get("slices", ["paper"]))
    return {s: found[s] for s in wanted} if all(s in found for s in wanted) else None


def ship(study: Study, jobs: int, dry_run: bool) -> None:
    """Copy every fully scored cell into `study.ship_to` (folder swapped in whole)."""
    for cell in study.cells:
        checkpoint = study.final_checkpoint(cell)
        scores = _scored_slices(study, cell) if checkpoint.exists() else None
        if scores is None:
            print(f"{cell.name}: not scored on every pair of every slice yet; not shipped")
            continue
        size = sum((checkpoint / name).stat().st_size for name in CHECKPOINT_FILES)
        if size > SHIP_LIMIT_BYTES:
            raise StudyError(f"{cell.name}: checkpoint is {size} bytes, over the {SHIP_LIMIT_BYTES} shipped per entry")
        target = study.ship_to / cell.name
        print(f"{cell.name}: shipping {size / 1e6:.2f} MB to {target}")
        if dry_run:
            continue
        staging = target.with_name(target.name + ".partial")
        shutil.rmtree(staging, ignore_errors=True)
        (staging / "checkpoint").mkdir(parents=True)
        for name in CHECKPOINT_FILES:
            shutil.copyfile(checkpoint / name, staging / "checkpoint" / name)
        for pair_slice, summary in scores.items():
            (staging / f"score_{pair_slice}.json").write_text(
                json.dumps(summary, separators=(",", ":"), sort_keys=True) + "\n")
        # the command as run, its paths relative to the folder holding the study's root
        relative = (argument.replace(f"{study.root.parent}/", "") for argument in train_arguments(study, cell))
        command = ["cw-server", "train", *relative]
        (staging / "train_command.txt").write_text(shlex.join(command) + "\n")
        if target.exists():
            shutil.rmtree(target)
        staging.replace(target)
    if not dry_run and study.ship_to.is_dir():
        (study.ship_to / "README.md").write_text(suite_readme(study.ship_to))


def offset_average(episodes: list[dict]) -> float:
    """The paper's headline from episode records: the success rate of each offset played,
    the offsets equally weighted (0 for no records). The report uses it too."""
    offsets = sorted({int(e["offset"]) for e in episodes})
    rates = [sum(bool(e["success"]) for e in episodes if int(e["offset"]) == o)
             / sum(1 for e in episodes if int(e["offset"]) == o) for o in offsets]
    return sum(rates) / len(rates) if rates else 0.0


def suite_readme(folder: Path) -> str:
    """The index of every shipped entry in `folder`, recomputed from its files."""
    lines = ["# Reference suite (issue 24): the study's world models as leaderboard entries", "",
             "Written by `python benchmarks/study.py benchmarks/study.toml --stage ship` (do not edit:",
             "the next ship rewrites it). Each folder: `checkpoint/` (config.json + model.safetensors),",
             "`score_paper.json` and `score_contact.json` (the results store's summary of its `cw-server",
             "batch` job on every pair of that slice, with the episode records, actions left out) and",
             "`train_command.txt` (run from the folder that holds the study's root). Score one again:",
             "`cw-server evaluate --checkpoint assets/reference/suite/CELL/checkpoint --task TASK`;",
             "its ONNX export: `cw-server export-onnx --checkpoint .../checkpoint --out CELL.onnx.tar`",
             "(tests/model/test_reference_suite.py replays recorded episodes with both).", "",
             "| entry | MB | paper slice, success % | contact slice, success % |", "| --- | ---: | ---: | ---: |"]
    for entry in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.endswith(".partial")):
        size = sum(f.stat().st_size for f in (entry / "checkpoint").iterdir()) / 1e6
        scores = {s: json.loads((entry / f"score_{s}.json").read_text()) for s in ("paper", "contact")
                  if (entry / f"score_{s}.json").exists()}
        cells = [f"{100 * offset_average(scores[s]['episodes']):.1f}" if s in scores else "-"
                 for s in ("paper", "contact")]
        lines.append(f"| {entry.name} | {size:.2f} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", type=Path)
    parser.add_argument("--stage", choices=(*STAGES, "all"), default="all")
    parser.add_argument("--jobs", type=int, default=1, help="collections or trainings run at once")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and the progress; run nothing")
    parser.add_argument("--trained-only", action="store_true",
                        help="score: only the cells trained so far (partial results of a study in progress)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    try:
        study = load_study(args.spec)
        print(f"study in {study.root}: {len(study.cells)} cells on {len(study.demonstrations)} tasks")
        for stage in [s for s in STAGES if s != "ship"] if args.stage == "all" else (args.stage,):
            if stage == "score":
                score(study, args.jobs, args.dry_run, args.trained_only)
            else:
                {"collect": collect, "train": train, "predict": predict,
                 "ship": ship}[stage](study, args.jobs, args.dry_run)
    except (StudyError, KeyError, TypeError) as error:
        print(f"study: {error}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as error:
        print(f"study: a stage failed ({error}); run the same command again to resume", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
