"""Write the whole leaderboard report into one folder (`cw-server leaderboard --out DIR`).

DIR/tables/    main_table.{md,csv,tex}, long_horizon.{md,csv,tex} (the main slice)
DIR/plots/     success_<task>.png per task, categories.png, tactile_gain.png (where a
               tactile entry has its vision-only counterpart)
DIR/videos/    <entry>-<episode>.mp4 (.gif without ffmpeg), a few per entry
DIR/index.html, DIR/entries/<entry>.html, DIR/style.css: the site (site.py)

Videos show each entry's first solved and first unsolved episode (then the next ones in
order), the most telling pair of rollouts; a record that cannot be replayed (scored on
another benchmark version) gets a note on its page instead. Rendering is the slow part
(a few seconds per video), so a video already in DIR from an earlier run is kept: an
entry's episodes never change, and a video file is only ever written whole.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cw_server.leaderboard import plots, tables
from cw_server.leaderboard.board import Board, board_of, slices
from cw_server.leaderboard.entries import Entry
from cw_server.leaderboard.site import EntryVideo, SiteContent, page_name, write_site
from cw_server.leaderboard.video import DEFAULT_CELL, GIF, VideoError, episode_video

TABLE_FORMATS = {"Markdown": ("md", tables.to_markdown), "CSV": ("csv", tables.to_csv),
                 "LaTeX": ("tex", tables.to_latex)}


@dataclass(frozen=True)
class ReportOptions:
    videos_per_entry: int = 2
    cell: int = DEFAULT_CELL  # px per view in the videos
    gif: bool | None = None  # None: mp4 where ffmpeg exists, else GIF


def video_episodes(entry: Entry, count: int) -> list[int]:
    """Indices of the episodes to film: the first solved, the first unsolved, then the rest."""
    solved = [i for i, r in enumerate(entry.episodes) if r["success"]]
    unsolved = [i for i, r in enumerate(entry.episodes) if not r["success"]]
    first = sorted(solved[:1] + unsolved[:1])
    rest = [i for i in range(len(entry.episodes)) if i not in first]
    return (first + rest)[:count]


def _write_tables(board: Board, out: Path) -> list[tuple[str, str, dict[str, Path]]]:
    parts = []
    for name, table in (("main_table", tables.main_table(board)), ("long_horizon", tables.long_horizon_table(board))):
        files = {}
        for kind, (suffix, render) in TABLE_FORMATS.items():
            files[kind] = Path("tables") / f"{name}.{suffix}"
            (out / files[kind]).parent.mkdir(parents=True, exist_ok=True)
            (out / files[kind]).write_text(render(table))
        parts.append((table.caption, tables.to_html(table), files))
    return parts


def _write_plots(board: Board, out: Path) -> list[Path]:
    made = [plots.category_bars(board, out / "plots" / "categories.png"),
            plots.tactile_gain_plot(board, out / "plots" / "tactile_gain.png")]
    made += [plots.success_curve(board, task, out / "plots" / f"success_{task}.png") for task in board.tasks]
    return [path.relative_to(out) for path in made if path is not None]


def _write_videos(entry: Entry, out: Path, options: ReportOptions) -> list[EntryVideo]:
    made = []
    for k in video_episodes(entry, options.videos_per_entry):
        path = Path("videos") / f"{page_name(entry).removesuffix('.html')}-{k}.mp4"
        done = [p for p in (path, path.with_suffix(GIF)) if (out / p).exists()]
        if done:  # made by an earlier run: an entry's episodes never change
            made.append(EntryVideo(k, done[0]))
            continue
        try:
            video = episode_video(entry.episodes[k], out / path, cell=options.cell,
                                  benchmark_version=entry.benchmark_version, gif=options.gif)
            made.append(EntryVideo(k, video.path.relative_to(out)))
        except VideoError as error:
            made.append(EntryVideo(k, None, str(error)))
    return made


def write_report(entries: Sequence[Entry], out: Path, options: ReportOptions = ReportOptions(),
                 on_progress: Callable[[str], None] | None = None) -> Path:
    """Tables, plots, videos and the site for `entries`; returns DIR/index.html."""
    say = on_progress or (lambda message: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    found = slices(entries)
    board = board_of(found[0]) if found else None
    table_parts: list[tuple[str, str, dict[str, Path]]] = []
    plot_paths: list[Path] = []
    if board is not None:
        table_parts = _write_tables(board, out)
        plot_paths = _write_plots(board, out)
        say(f"tables of {len(board.tasks)} tasks x {len(board.columns)} columns, {len(plot_paths)} plots")
    videos = {}
    for entry in [e for s in found for e in s.entries]:
        videos[entry.id] = _write_videos(entry, out, options)
        say(f"videos of {entry.id}: {len(videos[entry.id])}")
    return write_site(out, SiteContent(board, found[1:], table_parts, plot_paths, videos))
