"""The report as a static HTML site that needs no server: open DIR/index.html in a browser.

Every link is relative and every file it shows (tables, plots, videos, the style sheet)
lies inside DIR, so the folder can be copied, zipped or served as it is. No script runs.

* index.html: a main table per split and benchmark version over the entries that played
  their task's complete split (board.py), with its plots, then every task with its boards;
* tasks/<task>.html: the task's ranked boards, one per (split, benchmark version, slice),
  each exactly as `cw results` ranks it (its table carries `data-board`, its rows
  `data-job`, so a browser test can read the order back), with a success curve and the
  tactile gains of the ablation pairs on it;
* entries/<entry>.html: an entry's facts, per-offset metrics, rollout videos and
  provenance, as tables.

World models, baselines and action-stream policies are named as what they are: a policy
streams its own actions and has no planner, so its page shows no planner seeds.
"""
from __future__ import annotations

import html
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cw_client.shared.intervals import wilson_interval
from cw_client.shared.vocabulary import Split
from cw_server.leaderboard.board import Board, RankedBoard, category_of, task_order
from cw_server.leaderboard.entries import BASELINE, MODEL, POLICY, Entry
from cw_server.leaderboard.plots import Gain
from cw_server.leaderboard.video import GIF
from cw_server.provenance import now

ENTRIES_DIR, TASKS_DIR = "entries", "tasks"
ROLE_NAMES = {MODEL: "world model", BASELINE: "baseline", POLICY: "policy (action stream)"}
SEED_NAMES = {MODEL: "planner seeds", BASELINE: "seeds"}  # a policy's episodes are its own: no seeds to name
STYLE = """body { font-family: sans-serif; margin: 1.5em auto; padding: 0 1em; max-width: 1400px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border-bottom: 1px solid #ddd; padding: 0.25em 0.55em; text-align: right; vertical-align: top; }
th[scope=row], th { text-align: left; background: #f6f6f6; }
tr.rule { border-top: 2px solid #555; }
caption { font-weight: bold; text-align: left; padding: 0.3em 0; }
p.note { font-size: 0.85em; color: #555; max-width: 70em; }
.plots img, img.plot { max-width: 100%; margin: 0.3em; border: 1px solid #ddd; }
figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figure video, figure img { max-width: 640px; border: 1px solid #ccc; }
code { background: #f2f2f2; padding: 0 0.2em; }
table.facts td { text-align: left; }
table.board td:nth-child(-n+5) { text-align: left; }
table.facts table.facts { margin: 0; font-size: 1em; }
"""


@dataclass(frozen=True)
class EntryVideo:
    """A rollout video of one of an entry's episodes (by index into its records), or why
    none could be made."""

    episode: int
    path: Path | None  # relative to the site folder
    error: str | None = None


@dataclass(frozen=True)
class MainSection:
    """A main board with its tables (title, HTML fragment, format -> file) and plots."""

    board: Board
    tables: Sequence[tuple[str, str, dict[str, Path]]]
    plots: Sequence[Path]


@dataclass(frozen=True)
class SiteContent:
    mains: Sequence[MainSection]
    boards: Sequence[RankedBoard]  # every ranked board, in `cw results --split all`'s order
    curves: Mapping[str, Path]  # board id -> its success curve
    gains: Sequence[Gain]  # the ablation pairs of every board
    videos: Mapping[str, list[EntryVideo]]  # entry id -> its videos


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", text)


def page_name(entry: Entry) -> str:
    return _slug(entry.id) + ".html"


def task_page_name(task: str) -> str:
    return _slug(task) + ".html"


def board_slug(board: RankedBoard) -> str:
    """The board's id as a file name and anchor."""
    return _slug(board.id)


def board_anchor(board: RankedBoard) -> str:
    return "board-" + board_slug(board)


def _page(title: str, body: str, root: str) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f'<link rel="stylesheet" href="{root}style.css"></head><body>{body}</body></html>\n')


def _link(path: Path) -> str:
    return html.escape(path.as_posix(), quote=True)


def _rows(headers: Sequence[str], rows: Sequence[Sequence[str]], caption: str = "", attributes: str = "",
          row_attributes: Sequence[str] = ()) -> str:
    """A table of already escaped cells (`attributes`: the table tag's, escaped)."""
    head = "".join(f"<th>{h}</th>" for h in headers)
    body = "".join(f"<tr{row_attributes[k] if row_attributes else ''}>" + "".join(f"<td>{c}</td>" for c in row)
                   + "</tr>" for k, row in enumerate(rows))
    title = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    return f"<table{attributes}>{title}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _facts_table(facts: Sequence[tuple[str, str]]) -> str:
    """Rows of (name, already escaped value)."""
    rows = "".join(f'<tr><th scope="row">{html.escape(k)}</th><td>{v}</td></tr>' for k, v in facts)
    return f'<table class="facts"><tbody>{rows}</tbody></table>'


def _value(value: Any) -> str:
    """A provenance value as HTML: a mapping as a nested table, a list of plain values
    joined, a list of mappings as tables one under the other, anything else as text."""
    if isinstance(value, Mapping):
        return _facts_table([(str(k), _value(v)) for k, v in value.items()]) if value else "-"
    if isinstance(value, list | tuple):
        if all(not isinstance(v, Mapping | list | tuple) for v in value):
            return html.escape(", ".join("-" if v is None else str(v) for v in value)) or "-"
        return "".join(_value(v) for v in value)
    return "-" if value is None else html.escape(str(value))


def _count(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def _bounds(bounds: tuple[float, float] | None) -> str:
    return "-" if bounds is None else f"{100 * bounds[0]:.1f} - {100 * bounds[1]:.1f}"


def _minute(stamp: str | None) -> str:
    """An ISO time stamp to the minute ("2026-12-21 15:18"), as a board shows it."""
    return "-" if stamp is None else stamp[:16].replace("T", " ")


def role_name(entry: Entry) -> str:
    return ROLE_NAMES[entry.column.role]


def _board_table(board: RankedBoard) -> str:
    """The ranked board as `cw results` prints it, rows in its order."""
    offsets = board.offsets
    headers = ["rank", "submission", "what", "modalities", "family", "success %", "95 % interval (episode bootstrap)",
               "hard success %", "contact success %", *(f"@{o}" for o in offsets), "finished"]
    rows = []
    for rank, e in zip(board.ranks, board.entries, strict=True):
        link = f'<a href="../{ENTRIES_DIR}/{page_name(e)}">{html.escape(e.submission)}</a>'
        rows.append([str(rank), link, html.escape(role_name(e)), html.escape(", ".join(e.modalities) or "none"),
                     html.escape(e.family or "-"), _percent(e.success_rate), _bounds(e.success_interval),
                     _percent(e.hard_success_rate), _percent(e.contact_success_rate),
                     *(_percent(e.per_offset[o].success_rate) for o in offsets), html.escape(_minute(e.finished))])
    return _rows(headers, rows, attributes=f' class="board" data-board="{html.escape(board.id, quote=True)}"',
                 row_attributes=[f' data-job="{html.escape(e.id, quote=True)}"' for e in board.entries])


def _gains_table(gains: Sequence[Gain]) -> str:
    offsets = sorted({o for g in gains for o in g.per_offset})
    rows = [[html.escape(g.family),
             f'<a href="../{ENTRIES_DIR}/{page_name(g.tactile)}">{html.escape(g.tactile.submission)}</a> '
             f"({html.escape(g.tactile.column.label)})",
             f'<a href="../{ENTRIES_DIR}/{page_name(g.vision)}">{html.escape(g.vision.submission)}</a> '
             f"({html.escape(g.vision.column.label)})",
             f"{100 * g.overall:+.1f}",
             *(f"{100 * g.per_offset[o]:+.1f}" if o in g.per_offset else "-" for o in offsets)]
            for g in gains]
    return _rows(["family", "with touch", "without", "gain (points)", *(f"@{o}" for o in offsets)], rows,
                 caption="Tactile gain of the ablation pairs on this board")


def _main_section(section: MainSection) -> list[str]:
    board = section.board
    counts = f"{_count(len(board.entries), 'entry', 'entries')} on {_count(len(board.tasks), 'task', 'tasks')}"
    parts = [f"<h2>Main table: split {html.escape(board.split)}, benchmark {html.escape(board.version)}, "
             f"{html.escape(board.pair_slice)} slice</h2>",
             f"<p>{html.escape(board.describe())}; {counts}. Only entries that played every pair of the slice "
             "are in it; every slice has its ranked board on its task's page.</p>"]
    for title, fragment, files in section.tables:
        downloads = ", ".join(f'<a href="{_link(p)}">{html.escape(kind)}</a>' for kind, p in files.items())
        parts += [f"<h3>{html.escape(title)}</h3>", fragment, f"<p>Download: {downloads}</p>"]
    if section.plots:
        parts.append('<h3>Plots</h3><div class="plots">' + "".join(
            f'<a href="{_link(p)}"><img src="{_link(p)}" alt="{html.escape(p.stem)}"></a>' for p in section.plots)
            + "</div>")
    return parts


def _tasks_table(content: SiteContent) -> str:
    tasks = sorted({b.task for b in content.boards}, key=task_order)
    rows = []
    for task in tasks:
        boards = [b for b in content.boards if b.task == task]
        complete = [b for b in boards if b.full]
        best = ", ".join(f"{html.escape(b.entries[0].submission)} {_percent(b.entries[0].success_rate)} % "
                         f"({html.escape(b.split)})" for b in complete) or "-"
        rows.append([f'<a href="{TASKS_DIR}/{task_page_name(task)}">{html.escape(task)}</a>',
                     html.escape(category_of(task)), str(len(boards)), str(sum(len(b.entries) for b in boards)),
                     best])
    return _rows(["task", "category", "boards", "entries", "first on the complete split"], rows)


def index_page(content: SiteContent) -> str:
    parts = ["<h1>ContactWorld leaderboard</h1>", f"<p>Generated {html.escape(now())}.</p>"]
    if not content.boards:
        parts.append("<p>No finished entries yet.</p>")
        return _page("ContactWorld leaderboard", "".join(parts), "")
    parts.append('<p class="note">Entries are ranked per task on one board for each split, benchmark version and '
                 "slice of pairs, by success averaged over offsets, then success on hard pairs (competition ranks: "
                 "ties share a rank), exactly as <code>cw results</code> ranks them. World models plan; baselines "
                 "are the built-in controllers; policies stream their own actions.</p>")
    for section in content.mains:
        parts += _main_section(section)
    if not content.mains:
        parts.append("<p>No entry played its task's complete split yet (every pair of every offset), so there is "
                     "no main table: the boards of partial slices are on each task's page.</p>")
    parts += ["<h2>Tasks</h2>", _tasks_table(content)]
    return _page("ContactWorld leaderboard", "".join(parts), "")


def task_page(task: str, content: SiteContent) -> str:
    boards = [b for b in content.boards if b.task == task]
    body = [f'<p><a href="../index.html">Leaderboard</a></p><h1>{html.escape(task)}</h1>',
            f"<p>{_count(len(boards), 'board', 'boards')}, one per split, benchmark version and slice of pairs; "
            "entries on different boards are not ranked against each other.</p>"]
    for board in boards:
        extent = f"complete {board.pair_slice} slice" if board.full else "partial slice"
        body += [f'<h2 id="{board_anchor(board)}">{html.escape(board.title)}</h2>',
                 f"<p>{extent}, {_count(len(board.entries), 'entry', 'entries')}.</p>", _board_table(board)]
        curve = content.curves.get(board.id)
        if curve is not None:
            body.append(f'<img class="plot" src="../{_link(curve)}" alt="success against offset">')
        gains = [g for g in content.gains if g.tactile in board.entries]
        if gains:
            body.append(_gains_table(gains))
    return _page(f"{task}: ContactWorld leaderboard", "".join(body), "../")


def _mean_std(cell: dict, key: str, scale: float = 1.0, digits: int = 1) -> str:
    mean, std = cell[key]["mean"], cell[key]["std"]
    if mean is None:
        return "-"
    return f"{scale * mean:.{digits}f}" + (f" ± {scale * std:.{digits}f}" if std else "")


def _contact(cell: dict) -> str:
    rate = (cell.get("contact_success_rate") or {"mean": None, "std": None})
    count = cell.get("contact_pairs")
    return f"{_mean_std({'r': rate}, 'r', 100)} ({'-' if count is None else count})"


def _metrics_table(entry: Entry) -> str:
    headers = ["offset", "pairs", "episodes", "successes", "success %", "95 % interval", "hard success % (pairs)",
               "contact success % (pairs)",
               "steps to success (median)", "final obj pos cm (median)", "final obj rot deg", "final ee pos cm",
               "final ee rot deg", "planning cost", "sim faults"]
    rows = []
    for offset in entry.offsets:
        result = entry.per_offset[offset]
        cell = result.metrics
        low, high = wilson_interval(result.successes, result.episodes)
        rows.append([str(offset), str(cell["pairs"]), str(result.episodes), str(result.successes),
                     _mean_std(cell, "success_rate", 100), f"{100 * low:.1f} - {100 * high:.1f}",
                     f"{_mean_std(cell, 'hard_success_rate', 100)} ({cell['hard_pairs']})",
                     _contact(cell),
                     f"{_mean_std(cell, 'steps_to_success')} ({_mean_std(cell, 'steps_to_success_median')})",
                     f"{_mean_std(cell, 'object_position_m', 100)} "
                     f"({_mean_std(cell, 'object_position_m_median', 100)})",
                     _mean_std(cell, "object_orientation_deg"), _mean_std(cell, "ee_position_m", 100),
                     _mean_std(cell, "ee_orientation_deg"), _mean_std(cell, "planning_cost"),
                     str(cell["sim_faults"])])
    episodes = sum(r.episodes for r in entry.per_offset.values())
    successes = sum(r.successes for r in entry.per_offset.values())
    rows.append(["all (mean of offsets)", str(sum(entry.per_offset[o].metrics["pairs"] for o in entry.offsets)),
                 str(episodes), str(successes), _percent(entry.success_rate),
                 f"{_bounds(entry.success_interval)} (episode bootstrap)", "", _percent(entry.contact_success_rate),
                 *[""] * 6, ""])
    seeds = SEED_NAMES.get(entry.column.role, "runs")
    return _rows(headers, rows, f"Per goal offset (mean ± std over {seeds}; 95 % Wilson interval per offset, "
                                "episode-clustered bootstrap over offsets)")


def _video(entry: Entry, video: EntryVideo) -> str:
    record = entry.episodes[video.episode]
    outcome = f"solved in {record['steps']} steps" if record["success"] else f"not solved in {record['steps']} steps"
    caption = (f"episode {video.episode}: pair {record['pair']} at offset {record['offset']}, seed {record['seed']}, "
               f"{outcome}")
    folder = "" if entry.split == Split.DEV else " --benchmark SPLIT_DIR"  # the split's pairs are not shipped
    command = f"cw-server video --job {entry.id} --episode {video.episode}{folder} --out FILE"
    if video.path is None:
        media = f"<p>No video: {html.escape(video.error or 'unknown reason')}</p>"
    elif video.path.suffix == GIF:
        media = f'<img src="../{_link(video.path)}" alt="{html.escape(caption)}">'
    else:
        media = f'<video controls muted preload="metadata" src="../{_link(video.path)}"></video>'
    return (f"<figure>{media}<figcaption>{html.escape(caption)}<br><code>{html.escape(command)}</code>"
            "</figcaption></figure>")


def entry_page(entry: Entry, board: RankedBoard, videos: Sequence[EntryVideo]) -> str:
    """An entry's page; `board` is the ranked board it is on."""
    rank = board.ranks[board.entries.index(entry)]
    where = (f'<a href="../{TASKS_DIR}/{task_page_name(entry.task)}#{board_anchor(board)}">rank {rank} of '
             f"{len(board.entries)}</a> on {html.escape(board.title)}")
    role = entry.column.role
    facts = [("what", html.escape(role_name(entry))),
             ("modalities", html.escape(", ".join(entry.modalities) or "none")),
             *([("family", html.escape(entry.family))] if entry.family else []),
             ("task", html.escape(entry.task)), ("split", html.escape(entry.split)),
             ("benchmark", html.escape(entry.benchmark_version)), ("pair slice", html.escape(entry.pair_slice)),
             ("offsets", html.escape(", ".join(map(str, entry.offsets)))),
             ("pairs per offset", str(entry.pairs_per_offset)),
             *([(SEED_NAMES[role], html.escape(", ".join(map(str, entry.seeds))))] if role in SEED_NAMES else []),
             ("success (averaged over offsets)", f"{_percent(entry.success_rate)} %"), ("board", where)]
    body = [f'<p><a href="../index.html">Leaderboard</a> / <a href="../{TASKS_DIR}/{task_page_name(entry.task)}">'
            f"{html.escape(entry.task)}</a></p><h1>{html.escape(entry.submission)} on {html.escape(entry.task)}</h1>",
            _facts_table(facts), "<h2>Metrics</h2>",
            _metrics_table(entry), "<h2>Rollout videos</h2>",
            "<p>Re-rendered by restoring each pair's initial state and replaying the episode's actions: front and "
            "wrist cameras, the right finger's tactile image, tactile depth and force field (top), the same "
            "at the goal (bottom).</p>"]
    body += [_video(entry, v) for v in videos] or ["<p>No videos.</p>"]
    body += ["<h2>Provenance</h2>", _value(entry.provenance)]
    return _page(f"{entry.submission} on {entry.task}", "".join(body), "../")


def write_site(out: Path, content: SiteContent) -> Path:
    """Write index.html, style.css, a page per task and one per entry into `out`; returns
    the index."""
    (out / ENTRIES_DIR).mkdir(parents=True, exist_ok=True)
    (out / TASKS_DIR).mkdir(parents=True, exist_ok=True)
    (out / "style.css").write_text(STYLE)
    for board in content.boards:
        for entry in board.entries:
            page = entry_page(entry, board, content.videos.get(entry.id, []))
            (out / ENTRIES_DIR / page_name(entry)).write_text(page)
    for task in {b.task for b in content.boards}:
        (out / TASKS_DIR / task_page_name(task)).write_text(task_page(task, content))
    index = out / "index.html"
    index.write_text(index_page(content))
    return index
