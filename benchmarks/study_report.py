"""The reference suite's tables (issue 24), from the study's results store, beside the paper's.

    python benchmarks/study_report.py benchmarks/study.toml [--out FILE.md]

Reads what `benchmarks/study.py` scored (its root's `state/`, one entry per cell and
baseline per pair slice) and prints, per slice, in markdown:
  * the main table: each task's cells (success averaged over offsets, with the
    episode-clustered 95 % bootstrap interval) beside the baselines on the same pairs and
    the paper's number for the same task and observation (its Table 2, "Only" and "+FF");
  * the long-horizon table: per offset, each observation averaged over the tasks whose
    cell is scored, beside the paper's Table 3 (which averages all 12 tasks);
  * the tactile gain: point cloud + force field minus point cloud of the same task and
    seed, per offset (the paper: +2.3 points at 12 steps to +4.5 at 48), with the number of
    pairs both played;
  * the seed spread where a cell has a second seed;
  * the latent rollout errors (`predict` stage: `cw-server prediction-error` on held-out
    demonstrations): per cell, the error with the recorded actions at a few horizons and
    its ratio to the error with random actions. Latents of different models are different
    spaces, so raw errors compare only within a model; the ratio (how much the recorded
    actions help the prediction) compares across models, vision-only against tactile.
A cell or baseline not scored yet prints as "-", so the tables show a study in progress.
Every figure is recomputed here from the entries' episode records (successes over
episodes), not read from a summary.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from pathlib import Path

from cw_client.shared.intervals import episode_bootstrap
from cw_server.leaderboard.entries import Entry
from cw_server.leaderboard.store_entries import load_store

from study import Cell, Study, load_study, offset_average

POINTCLOUD_FF = "pointcloud,tactile_force_field_right"
# The paper's Table 2 (success %, averaged over the four offsets) for the study's tasks, in
# its "Only" columns and PointCloud "+FF".
PAPER_MAIN = {
    "insertion_usb": {"wrist": 21.0, "front": 29.8, "pointcloud": 42.3, POINTCLOUD_FF: 50.3},
    "disassembly_barbed_spike": {"wrist": 20.8, "front": 24.0, "pointcloud": 53.3, POINTCLOUD_FF: 56.5},
    "screwing_nut": {"wrist": 17.0, "front": 18.3, "pointcloud": 20.3, POINTCLOUD_FF: 25.0},
    "exploration_sorting_dim": {"wrist": 12.3, "front": 13.5, "pointcloud": 16.8, POINTCLOUD_FF: 18.3},
}
# The paper's Table 3: per offset, averaged over all 12 tasks.
PAPER_OFFSETS = {
    12: {"wrist": 41.4, "front": 44.8, "pointcloud": 52.1, POINTCLOUD_FF: 54.4},
    24: {"wrist": 21.1, "front": 23.7, "pointcloud": 36.6, POINTCLOUD_FF: 41.6},
    36: {"wrist": 12.3, "front": 11.7, "pointcloud": 23.7, POINTCLOUD_FF: 27.8},
    48: {"wrist": 8.2, "front": 7.9, "pointcloud": 16.0, POINTCLOUD_FF: 20.5},
}
BASELINES = ("zero", "hold", "random", "centroid", "reach", "replay")
LABELS = {"wrist": "Wrist", "front": "Front", "pointcloud": "PointCloud", POINTCLOUD_FF: "PointCloud+FF"}


def rate(episodes: Iterable[dict]) -> tuple[float, int] | None:
    """(success fraction, episodes) of episode records; None for none."""
    played = list(episodes)
    if not played:
        return None
    return sum(bool(e["success"]) for e in played) / len(played), len(played)


def offset_episodes(entry: Entry, offset: int) -> list[dict]:
    return [e for e in entry.episodes if int(e["offset"]) == offset]


def average_over_offsets(entry: Entry) -> float:
    """The paper's headline: the offsets' success rates averaged with equal weight."""
    return offset_average(list(entry.episodes))


def latest(entries: list[Entry], name: str, task: str, pair_slice: str) -> Entry | None:
    """The last finished entry of that submission on that task and slice."""
    found = [e for e in entries if e.submission == name and e.task == task and e.pair_slice == pair_slice]
    return max(found, key=lambda e: e.finished or "") if found else None


def _cell(entry: Entry | None) -> str:
    if entry is None:
        return "-"
    low, high = episode_bootstrap(list(entry.episodes))
    return f"{100 * average_over_offsets(entry):.1f} [{100 * low:.0f}-{100 * high:.0f}]"


def main_table(study: Study, entries: list[Entry], pair_slice: str) -> list[str]:
    observations = list(dict.fromkeys(c.modalities for c in study.cells))
    head = ["task", *(f"{LABELS.get(m, m)} (paper)" for m in observations), *BASELINES]
    lines = ["| " + " | ".join(head) + " |", "| --- |" + " ---: |" * (len(head) - 1)]
    for task in study.demonstrations:
        row = [task]
        for modalities in observations:
            entry = latest(entries, Cell(task, modalities, 0).name, task, pair_slice)
            paper = PAPER_MAIN.get(task, {}).get(modalities)
            row.append(f"{_cell(entry)} ({'-' if paper is None else f'{paper:.1f}'})")
        for baseline in BASELINES:
            entry = latest(entries, baseline, task, pair_slice)
            row.append("-" if entry is None else f"{100 * average_over_offsets(entry):.1f}")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def offset_table(study: Study, entries: list[Entry], pair_slice: str) -> list[str]:
    observations = list(dict.fromkeys(c.modalities for c in study.cells))
    lines = ["| offset | " + " | ".join(f"{LABELS.get(m, m)} (paper, 12 tasks)" for m in observations) + " |",
             "| ---: |" + " ---: |" * len(observations)]
    for offset, paper in PAPER_OFFSETS.items():
        row = [str(offset)]
        for modalities in observations:
            scored = [latest(entries, Cell(task, modalities, 0).name, task, pair_slice)
                      for task in study.demonstrations]
            rates = [rate(offset_episodes(e, offset)) for e in scored if e is not None]
            rates = [r for r in rates if r is not None]
            ours = "-" if not rates else f"{100 * sum(r[0] for r in rates) / len(rates):.1f} ({len(rates)} tasks)"
            row.append(f"{ours} ({paper.get(modalities, '-')})")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def gain_table(study: Study, entries: list[Entry], pair_slice: str) -> list[str]:
    """PointCloud+FF minus PointCloud, same task and seed, on the pairs both played."""
    lines = ["| task | seed | " + " | ".join(f"offset {o}" for o in PAPER_OFFSETS) + " | average | paper |",
             "| --- | ---: |" + " ---: |" * (len(PAPER_OFFSETS) + 2)]
    seeds = sorted({c.seed for c in study.cells})
    for task in study.demonstrations:
        for seed in seeds:
            tactile = latest(entries, Cell(task, POINTCLOUD_FF, seed).name, task, pair_slice)
            vision = latest(entries, Cell(task, "pointcloud", seed).name, task, pair_slice)
            if tactile is None or vision is None:
                continue
            gains = []
            for offset in PAPER_OFFSETS:
                both = {(e["pair"], e["seed"]) for e in offset_episodes(vision, offset)} & \
                       {(e["pair"], e["seed"]) for e in offset_episodes(tactile, offset)}
                t = rate(e for e in offset_episodes(tactile, offset) if (e["pair"], e["seed"]) in both)
                v = rate(e for e in offset_episodes(vision, offset) if (e["pair"], e["seed"]) in both)
                gains.append(None if t is None or v is None else (100 * (t[0] - v[0]), t[1]))
            known = [g[0] for g in gains if g is not None]
            paper = PAPER_MAIN.get(task, {})
            paper_gain = f"{paper[POINTCLOUD_FF] - paper['pointcloud']:+.1f}" if paper else "-"
            average = f"{sum(known) / len(known):+.1f}" if known else "-"
            cells = " | ".join("-" if g is None else f"{g[0]:+.1f} ({g[1]})" for g in gains)
            lines.append(f"| {task} | {seed} | {cells} | {average} | {paper_gain} |")
    return lines


def seed_spread(study: Study, entries: list[Entry], pair_slice: str) -> list[str]:
    lines = []
    for task in study.demonstrations:
        for modalities in dict.fromkeys(c.modalities for c in study.cells if c.task == task):
            scored = {c.seed: latest(entries, c.name, task, pair_slice) for c in study.cells
                      if c.task == task and c.modalities == modalities}
            rates = {seed: average_over_offsets(e) for seed, e in scored.items() if e is not None}
            if len(rates) > 1:
                lines.append(f"- {task} {LABELS.get(modalities, modalities)}: "
                             + ", ".join(f"seed {s} {100 * r:.1f}" for s, r in sorted(rates.items()))
                             + f" (spread {100 * (max(rates.values()) - min(rates.values())):.1f} points)")
    return lines


def rollout_table(study: Study) -> list[str]:
    """Each cell's measured rollout errors: MSE with the recorded actions at k = 1, the
    middle and the last horizon step, each with its ratio to the random actions' MSE."""
    lines = []
    for cell in study.cells:
        path = study.prediction(cell)
        if not path.exists():
            continue
        errors = json.loads(path.read_text())
        horizon, true, random = errors["horizon"], errors["mse"]["true"], errors["mse"]["random"]
        steps = sorted({1, (horizon + 1) // 2, horizon})
        if not lines:
            lines = ["| cell | windows | " + " | ".join(f"k={k}: true (true/random)" for k in steps) + " |",
                     "| --- | ---: |" + " ---: |" * len(steps)]
        cells = " | ".join(f"{true[k - 1]:.4f} ({true[k - 1] / random[k - 1]:.2f})" for k in steps)
        lines.append(f"| {cell.name} | {errors['windows']} | {cells} |")
    return lines


def report(study: Study) -> str:
    loaded = load_store(study.root / "state")
    entries = loaded.entries
    slices = list(study.score.get("slices", ["paper"]))
    scored = {e.submission for e in entries}
    done = [c.name for c in study.cells if c.name in scored]
    out = [f"Study at {study.root}: {len(done)} of {len(study.cells)} cells scored "
           f"({', '.join(c.name for c in study.cells if c.name not in scored) or 'none'} not yet)."]
    if loaded.skipped:
        out.append(f"Skipped store rows: {loaded.skipped}")
    for pair_slice in slices:
        out += ["", f"### Slice `{pair_slice}`: success % averaged over offsets [episode-bootstrap 95 %] "
                    "(paper), baselines on the same pairs", "", *main_table(study, entries, pair_slice),
                "", f"Per offset, `{pair_slice}` slice, averaged over the tasks scored (paper: all 12 tasks)", "",
                *offset_table(study, entries, pair_slice),
                "", f"Tactile gain, `{pair_slice}` slice: PointCloud+FF minus PointCloud, points (pairs both played)",
                "", *gain_table(study, entries, pair_slice)]
        spread = seed_spread(study, entries, pair_slice)
        if spread:
            out += ["", f"Seed spread, `{pair_slice}` slice:", *spread]
    rollouts = rollout_table(study)
    if rollouts:
        out += ["", "### Latent rollout error on held-out demonstrations (MSE per latent dimension; "
                    "in brackets its ratio to random actions': lower means the model uses its actions)", "",
                *rollouts]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", type=Path)
    parser.add_argument("--out", type=Path, help="write the markdown here too")
    args = parser.parse_args(argv)
    text = report(load_study(args.spec))
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
