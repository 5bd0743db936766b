"""Leaderboard plots as PNG files (matplotlib's object API on the Agg canvas: no display,
no global pyplot state).

* success against goal offset, one figure per ranked board (a task on one slice), one line
  per entry in rank order (the first `CURVE_ENTRIES`), with 95 % Wilson intervals from the
  episodes played at each offset, and the average over offsets at the right ("avg") with
  its 95 % episode-clustered bootstrap interval (cw_client.shared.intervals: the offsets share
  held-out episodes, so they are not independent);
* success per category on a main board, grouped bars per column (mean over the category's
  tasks);
* the tactile gain: for every ablation pair (`tactile_gains`: two world models of one
  declared family that differ only in their tactile modalities, on one board), the
  difference in points on each task, averaged over offsets, and per offset averaged over
  the tasks (the paper's figures 4 and 5b). Two unrelated models are never subtracted,
  whatever their modalities.

Text is set in FONT_PT points or more, at DPI pixels per inch, and no figure is wider than
MAX_WIDTH_IN: the site shows plots at their own size (cw_server.leaderboard.site), so
text is at least FONT_PT * DPI / 72 pixels high on the page. Each figure is built by a
`*_figure` function (what the tests inspect) and saved by its namesake.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cw_client.shared.intervals import wilson_interval
from cw_client.shared.vocabulary import SubmissionKind
from cw_server.leaderboard.board import Board, RankedBoard
from cw_server.leaderboard.entries import Entry, tactile_of

DPI = 100
FONT_PT = 10  # the smallest text: ticks and legends (14 px at DPI 100)
LABEL_PT, TITLE_PT = 11, 12
MAX_WIDTH_IN = 11.0  # 1100 px: narrower than the page's content, so plots are never scaled down
CURVE_ENTRIES = 10  # lines on a success curve, best ranked first: more are not legible
PLANNER_RUN_KEYS = ("envs", "threads")  # how a plan was computed, not what: ablation pairs may differ in them


def _colour(index: int) -> tuple[float, float, float, float]:
    return colormaps["tab10"](index % 10)


def _figure(width_in: float, height_in: float) -> Figure:
    return Figure(figsize=(min(MAX_WIDTH_IN, width_in), height_in), dpi=DPI)


def _style(axes: Axes, *, title: str, xlabel: str | None = None, ylabel: str | None = None) -> None:
    axes.set_title(title, fontsize=TITLE_PT)
    if xlabel:
        axes.set_xlabel(xlabel, fontsize=LABEL_PT)
    if ylabel:
        axes.set_ylabel(ylabel, fontsize=LABEL_PT)
    axes.tick_params(labelsize=FONT_PT)


def _save(figure: Figure, path: Path) -> Path:
    FigureCanvasAgg(figure)  # render with Agg whatever backend pyplot would pick: no display needed
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def success_curve_figure(board: RankedBoard) -> Figure:
    """Success (%) against goal offset on one ranked board: a line with Wilson intervals per
    entry (best ranked first), and the offset average with its bootstrap interval."""
    figure = _figure(6.4, 4.2)
    axes = figure.subplots()
    offsets = board.offsets
    average_at = offsets[-1] + (offsets[-1] - offsets[0]) / max(1, len(offsets) - 1) if len(offsets) > 1 \
        else offsets[0] + 6
    shown = list(zip(board.ranks, board.entries, strict=True))[:CURVE_ENTRIES]
    for k, (rank, entry) in enumerate(shown):
        results = [entry.per_offset[o] for o in offsets]
        rate = np.array([r.successes / r.episodes for r in results])
        bounds = np.array([wilson_interval(r.successes, r.episodes) for r in results])
        error = 100 * np.stack([rate - bounds[:, 0], bounds[:, 1] - rate])
        axes.errorbar(offsets, 100 * rate, yerr=error, marker="o", capsize=3, label=f"{rank}. {entry.submission}",
                      color=_colour(k))
        average = entry.success_interval
        if average is not None:
            spread = 100 * np.array([[entry.success_rate - average[0]], [average[1] - entry.success_rate]])
            axes.errorbar([average_at], [100 * entry.success_rate], yerr=np.clip(spread, 0, None), marker="s",
                          capsize=3, color=_colour(k))
    axes.set_xticks([*offsets, average_at], [*map(str, offsets), "avg"])
    axes.set_ylim(-3, 103)
    more = f" (best {CURVE_ENTRIES} of {len(board.entries)})" if len(board.entries) > CURVE_ENTRIES else ""
    _style(axes, title=f"{board.task}{more}", xlabel="goal offset (steps); 95 % Wilson, bootstrap on avg",
           ylabel="success (%)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=FONT_PT, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return figure


def success_curve(board: RankedBoard, path: Path) -> Path:
    return _save(success_curve_figure(board), path)


def category_bars_figure(board: Board) -> Figure:
    """Success (%) per task category on a main board: one bar per column, the mean over the
    category's tasks scored in that column."""
    categories = board.categories()
    figure = _figure(max(6.4, 1.8 * len(categories) + 3), 4.2)
    axes = figure.subplots()
    width = 0.8 / len(board.columns)
    for k, column in enumerate(board.columns):
        heights = [np.mean(rates) if (rates := [e.success_rate for t in tasks if (e := board.cell(t, column))])
                   else np.nan for _, tasks in categories]
        axes.bar(np.arange(len(categories)) + (k - (len(board.columns) - 1) / 2) * width, 100 * np.array(heights),
                 width, label=column.label, color=_colour(k))
    axes.set_xticks(np.arange(len(categories)), [c.capitalize() for c, _ in categories])
    axes.set_ylim(0, 100)
    _style(axes, title="Success averaged over offsets, per category", ylabel="success (%)")
    axes.grid(axis="y", alpha=0.3)
    axes.legend(fontsize=FONT_PT, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return figure


def category_bars(board: Board, path: Path) -> Path:
    return _save(category_bars_figure(board), path)


@dataclass(frozen=True)
class Gain:
    """A tactile entry's gain over its ablation partner without touch, on one board."""

    family: str
    tactile: Entry
    vision: Entry
    overall: float  # difference of the success rates averaged over offsets
    per_offset: dict[int, float]

    @property
    def task(self) -> str:
        return self.tactile.task

    @property
    def label(self) -> str:
        return f"{self.family}: {self.tactile.column.label} vs {self.vision.column.label}"


def _ablation_key(entry: Entry, modalities: Iterable[str]) -> tuple:
    """What two entries of an ablation pair share: family, planner settings, seeds (and, for
    the one without touch, the modalities left when the tactile ones are taken away)."""
    planner = {k: v for k, v in (entry.provenance.get("planner") or {}).items() if k not in PLANNER_RUN_KEYS}
    return (entry.family, json.dumps(planner, sort_keys=True), entry.seeds, frozenset(modalities))


def tactile_gains(boards: Iterable[RankedBoard]) -> list[Gain]:
    """Every ablation pair on each board: two world models that declare one family, scored
    on the same board with the same planner settings and seeds, whose modalities differ only
    in that one has tactile modalities the other lacks. Of several entries with the same
    modalities, the best ranked stands for them."""
    gains = []
    for board in boards:
        best: dict[tuple, Entry] = {}
        for entry in board.entries:  # rank order
            if entry.family is not None and entry.kind == SubmissionKind.CHECKPOINT:
                best.setdefault(_ablation_key(entry, entry.modalities), entry)
        for entry in best.values():
            vision = [m for m in entry.modalities if tactile_of(m) is None]
            if len(vision) == len(entry.modalities) or not vision:
                continue
            partner = best.get(_ablation_key(entry, vision))
            if partner is not None:
                gains.append(Gain(str(entry.family), entry, partner, entry.success_rate - partner.success_rate,
                                  {o: entry.per_offset[o].success_rate - partner.per_offset[o].success_rate
                                   for o in board.offsets}))
    return gains


def tactile_gain_figure(gains: Sequence[Gain]) -> Figure:
    """Gain in points per task (bars) and per offset (lines, mean over tasks), one colour per
    family and modality pair."""
    labels = list(dict.fromkeys(g.label for g in gains))
    tasks = list(dict.fromkeys(g.task for g in gains))
    offsets = sorted({o for g in gains for o in g.per_offset})
    figure = _figure(max(8.0, 0.9 * len(tasks) + 6), 4.4)
    by_task, by_offset = figure.subplots(1, 2, gridspec_kw={"width_ratios": [max(2, len(tasks)), 2]})
    width = 0.8 / len(labels)
    for k, label in enumerate(labels):
        mine = {g.task: g for g in gains if g.label == label}
        heights = [100 * mine[t].overall if t in mine else np.nan for t in tasks]
        by_task.bar(np.arange(len(tasks)) + (k - (len(labels) - 1) / 2) * width, heights, width, label=label,
                    color=_colour(k))
        by_offset.plot(offsets, [100 * np.mean([g.per_offset[o] for g in mine.values() if o in g.per_offset])
                                 for o in offsets], marker="o", label=label, color=_colour(k))
    by_task.axhline(0, color="black", linewidth=0.8)
    by_task.set_xticks(np.arange(len(tasks)), tasks, rotation=30, ha="right")
    _style(by_task, title="Tactile gain over the same model without touch", ylabel="gain (points)")
    figure.legend(*by_task.get_legend_handles_labels(), fontsize=FONT_PT, loc="lower center",
                  bbox_to_anchor=(0.5, 1.0), ncols=min(3, len(labels)), frameon=False)
    by_offset.axhline(0, color="black", linewidth=0.8)
    by_offset.set_xticks(offsets)
    _style(by_offset, title="per offset (mean over tasks)", xlabel="goal offset (steps)")
    by_offset.grid(alpha=0.3)
    return figure


def tactile_gain_plot(gains: Sequence[Gain], path: Path) -> Path | None:
    """The gain figure, None when there is no ablation pair."""
    return _save(tactile_gain_figure(gains), path) if gains else None
