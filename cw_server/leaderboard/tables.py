"""The paper's two result tables from a main board (complete splits only,
cw_server.leaderboard.board), as Markdown, CSV, LaTeX and HTML.

* main table (the paper's "main_results"): tasks grouped by category as rows, modality
  combinations as columns, each cell the success rate averaged over the goal offsets with
  its 95 % episode-clustered bootstrap interval (`cw_client.shared.intervals`; none on the
  average over tasks), the best modality combination of each row in bold (unless all
  tie), and the average over tasks;
* long-horizon table ("long_horizon"): one row per goal offset, each cell the success at
  that offset averaged over the tasks of its column.

World models fill the modality columns; built-in baselines and action-stream policies
(which plan with no world model) have columns of their own under their own headings, and
are never bold. A table is built once (`Table`) and each format only renders it, so the
four files can never disagree. Markdown, LaTeX and HTML print percentages with one decimal, as the paper
does; CSV keeps full precision for further analysis. A missing cell reads "-".
"""
from __future__ import annotations

import csv
import html
import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cw_client.shared.modalities import POINTCLOUD
from cw_server.leaderboard.board import Board
from cw_server.leaderboard.entries import BASELINE, MODEL, ONLY, POLICY, TACTILE_LABELS, VISUAL_LABELS, Column

MISSING = "-"
NAMED_GROUPS = {BASELINE: "Baselines", POLICY: "Policies (action streams)"}
OTHER_MODELS = "Other world models"


@dataclass(frozen=True)
class Row:
    labels: tuple[str, ...]
    values: tuple[float | None, ...]  # success rates in [0, 1]
    bold: frozenset[int] = frozenset()  # value positions printed in bold
    rule_before: bool = False  # a rule above the row (a new category, the average)
    intervals: tuple[tuple[float, float] | None, ...] = ()  # per value, its interval (empty: none in the row)

    def interval(self, k: int) -> tuple[float, float] | None:
        return self.intervals[k] if self.intervals else None


@dataclass(frozen=True)
class Table:
    caption: str
    stub: tuple[str, ...]  # headers of the label columns
    columns: tuple[Column, ...]
    rows: tuple[Row, ...]
    note: str

    @property
    def headers(self) -> list[str]:
        return [*self.stub, *(c.label for c in self.columns)]


def _group(column: Column) -> tuple[str, str]:
    """(group header, sub-header) of a column for the two-line LaTeX header."""
    if column.visual is not None and column.order[0] == 0:
        view = "PointCloud" if column.visual == POINTCLOUD else f"{VISUAL_LABELS[column.visual]} View"
        return view, TACTILE_LABELS[column.tactile] if column.tactile else ONLY
    return NAMED_GROUPS.get(column.role, OTHER_MODELS), column.label


def _best(values: Sequence[float | None], columns: Sequence[Column]) -> frozenset[int]:
    """Positions of the row's best modality combination (baselines and policies are not
    ranked); none where all combinations tie, as nothing then stands out."""
    ranked = [(v, i) for i, (v, c) in enumerate(zip(values, columns, strict=True))
              if v is not None and c.visual is not None and c.role == MODEL]
    if len({v for v, _ in ranked}) < 2:
        return frozenset()
    top = max(v for v, _ in ranked)
    return frozenset(i for v, i in ranked if v == top)


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _coverage_note(board: Board) -> str:
    short = [f"{c.label} ({sum(board.cell(t, c) is not None for t in board.tasks)} of {len(board.tasks)})"
             for c in board.columns if any(board.cell(t, c) is None for t in board.tasks)]
    return f" Averages cover only the tasks scored: {', '.join(short)}." if short else ""


def _roles_note(board: Board) -> str:
    roles = {c.role for c in board.columns}
    parts = ([f"{NAMED_GROUPS[BASELINE].lower()} are the built-in controllers"] if BASELINE in roles else []) + (
        ["policies are action streams from the submitter's own controller"] if POLICY in roles else [])
    return f" Columns apart from the world models, which plan: {'; '.join(parts)}." if parts else ""


def main_table(board: Board) -> Table:
    rows: list[Row] = []
    for category, tasks in board.categories():
        for i, task in enumerate(tasks):
            entries = [board.cell(task, c) for c in board.columns]
            values = tuple(None if e is None else e.success_rate for e in entries)
            rows.append(Row((category.capitalize() if i == 0 else "", task), values, _best(values, board.columns),
                            rule_before=i == 0 and bool(rows),
                            intervals=tuple(None if e is None else e.success_interval for e in entries)))
    average = tuple(_mean([v for r in rows if (v := r.values[k]) is not None]) for k in range(len(board.columns)))
    rows.append(Row(("Average", ""), average, _best(average, board.columns), rule_before=True))
    return Table("Planning success rates (%) across modality combinations", ("Category", "Task"), board.columns,
                 tuple(rows), f"Each entry is the success rate averaged over goal offsets "
                 f"{', '.join(map(str, board.offsets))} ({board.describe()}), in brackets its 95 % interval "
                 f"from a bootstrap over held-out episodes (each carrying its pairs at every offset); bold: the "
                 f"best modality combination of the row.{_roles_note(board)}{_coverage_note(board)}")


def long_horizon_table(board: Board) -> Table:
    rows: list[Row] = []
    for offset in board.offsets:
        values = tuple(_mean([e.per_offset[offset].success_rate for t in board.tasks
                              if (e := board.cell(t, c)) is not None]) for c in board.columns)
        rows.append(Row((str(offset),), values, _best(values, board.columns)))
    return Table("Planning success (%) under increasing goal offsets", ("Offset steps",), board.columns, tuple(rows),
                 f"Each entry is the success rate at one goal offset averaged over the tasks of its column "
                 f"({board.describe()}).{_roles_note(board)}{_coverage_note(board)}")


def _percent(value: float | None) -> str:
    return MISSING if value is None else f"{100 * value:.1f}"


def _bracket(bounds: tuple[float, float] | None) -> str:
    return "" if bounds is None else f" [{100 * bounds[0]:.1f}, {100 * bounds[1]:.1f}]"


def to_markdown(table: Table) -> str:
    lines = [f"**{table.caption}**", "", "| " + " | ".join(table.headers) + " |",
             "|" + "---|" * len(table.stub) + "---:|" * len(table.columns)]
    for row in table.rows:
        cells = [(f"**{_percent(v)}**" if i in row.bold else _percent(v)) + _bracket(row.interval(i))
                 for i, v in enumerate(row.values)]
        lines.append("| " + " | ".join([*row.labels, *cells]) + " |")
    return "\n".join([*lines, "", table.note, ""])


def to_csv(table: Table) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*table.stub, *(f"{c.label} success %{suffix}" for c in table.columns
                                    for suffix in ("", " low", " high"))])
    for row in table.rows:
        cells = []
        for k, v in enumerate(row.values):
            bounds = row.interval(k)
            cells += ["" if v is None else repr(100 * v), *(("", "") if bounds is None else
                                                            (repr(100 * bounds[0]), repr(100 * bounds[1])))]
        writer.writerow([*row.labels, *cells])
    return out.getvalue()


_TEX = {"&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#", "$": r"\$", "{": r"\{", "}": r"\}",
        "\\": r"\textbackslash{}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _tex(text: str) -> str:
    return "".join(_TEX.get(char, char) for char in text)


def to_latex(table: Table) -> str:
    """A booktabs table with the paper's two-line header (view, then tactile addition)."""
    groups: list[tuple[str, int]] = []
    for column in table.columns:
        name = _group(column)[0]
        groups = groups[:-1] + [(name, groups[-1][1] + 1)] if groups and groups[-1][0] == name else [*groups, (name, 1)]
    spec = "l" * len(table.stub) + "".join("|" + "r" * n for _, n in groups)
    stub = len(table.stub)
    head = " & ".join([""] * stub + [rf"\multicolumn{{{n}}}{{c}}{{{_tex(name)}}}" for name, n in groups])
    rules, start = [], stub + 1
    for _, n in groups:
        rules.append(rf"\cmidrule(lr){{{start}-{start + n - 1}}}")
        start += n
    sub = " & ".join([_tex(s) for s in table.stub] + [_tex(_group(c)[1]) for c in table.columns])
    lines = [r"\begin{table*}[t]", r"\centering", rf"\caption{{{_tex(table.caption)}}}", r"\scriptsize",
             rf"\begin{{tabular}}{{{spec}}}", r"\toprule", head + r" \\", "".join(rules), sub + r" \\", r"\midrule"]
    for row in table.rows:
        if row.rule_before:
            lines.append(r"\midrule")
        cells = [(rf"\textbf{{{_percent(v)}}}" if i in row.bold else _percent(v))
                 + (rf"\,{{\tiny{_tex(_bracket(row.interval(i)))}}}" if row.interval(i) else "")
                 for i, v in enumerate(row.values)]
        lines.append(" & ".join([_tex(label) for label in row.labels] + cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", "", rf"\parbox{{0.9\linewidth}}{{\footnotesize {_tex(table.note)}}}",
              r"\end{table*}", ""]
    return "\n".join(lines)


def to_html(table: Table) -> str:
    """The table as an HTML fragment (escaped) under a heading of the caller's, for the report site."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in table.headers)
    body = []
    for row in table.rows:
        labels = "".join(f'<th scope="row">{html.escape(label)}</th>' for label in row.labels)
        cells = "".join((f"<td><strong>{_percent(v)}</strong>" if i in row.bold else f"<td>{_percent(v)}")
                        + (f'<small>{_bracket(row.interval(i))}</small>' if row.interval(i) else "") + "</td>"
                        for i, v in enumerate(row.values))
        opening = '<tr class="rule">' if row.rule_before else "<tr>"
        body.append(f"{opening}{labels}{cells}</tr>")
    return (f'<table class="board"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'
            f'<p class="note">{html.escape(table.note)}</p>')
