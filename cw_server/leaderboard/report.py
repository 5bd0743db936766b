"""Write the whole leaderboard report into one folder (`cw-server leaderboard --out DIR`).

DIR/tables/    main_table.{md,csv,tex}, long_horizon.{md,csv,tex} of the first main board
               (complete splits, board.py); of any other, with -<split>-<version> added
DIR/plots/     categories.png and tactile_gain.png (where an ablation pair exists) per main
               board, likewise suffixed; success_<board>.png per ranked board
DIR/videos/    <entry>-<episode>.mp4 (.gif without ffmpeg), a few per entry
DIR/index.html, DIR/tasks/<task>.html, DIR/entries/<entry>.html, DIR/style.css: the site

Videos show each entry's first solved and first unsolved episode (then the next ones in
order), the most telling pair of rollouts. They replay the entry's pairs, so they need the
pair folder of its benchmark version: the shipped dev split is always at hand, a private
test split only where `ReportOptions.benchmarks` names its folder. An entry whose pairs
are not at hand gets a note on its page instead, and the progress line says no video was
written. A test-split video shows the split's secret goals, so it is written 0600, as the
split's own files are. Rendering is the slow part (a few seconds per video), so a video
already in DIR from an earlier run is kept: an entry's episodes never change, and a video
file is only ever written whole.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cw_client.shared.leaderboard import PAPER_SLICE
from cw_client.shared.vocabulary import Split
from cw_server.data.pairs import BENCHMARK_DIR, MANIFEST_PATH, read_manifest
from cw_server.leaderboard import plots, tables
from cw_server.leaderboard.board import Board, RankedBoard, main_boards, ranked_boards
from cw_server.leaderboard.entries import Entry
from cw_server.leaderboard.site import EntryVideo, MainSection, SiteContent, board_slug, page_name, write_site
from cw_server.leaderboard.video import DEFAULT_CELL, GIF, PRIVATE_MODE, VideoError, episode_video

TABLE_FORMATS = {"Markdown": ("md", tables.to_markdown), "CSV": ("csv", tables.to_csv),
                 "LaTeX": ("tex", tables.to_latex)}


@dataclass(frozen=True)
class ReportOptions:
    videos_per_entry: int = 2
    cell: int = DEFAULT_CELL  # px per view in the videos
    gif: bool | None = None  # None: mp4 where ffmpeg exists, else GIF
    benchmarks: tuple[Path, ...] = ()  # pair folders besides the shipped one (private test splits)


def pair_folders(extra: Sequence[Path]) -> dict[str, Path]:
    """Benchmark version -> the folder holding its pairs: the shipped split and `extra`."""
    folders = [BENCHMARK_DIR, *extra]
    return {read_manifest(Path(f) / MANIFEST_PATH.name)["benchmark_version"]: Path(f) for f in folders}


def video_episodes(entry: Entry, count: int) -> list[int]:
    """Indices of the episodes to film: the first solved, the first unsolved, then the rest."""
    solved = [i for i, r in enumerate(entry.episodes) if r["success"]]
    unsolved = [i for i, r in enumerate(entry.episodes) if not r["success"]]
    first = sorted(solved[:1] + unsolved[:1])
    rest = [i for i in range(len(entry.episodes)) if i not in first]
    return (first + rest)[:count]


def _suffix(k: int, board: Board) -> str:
    chosen = "" if board.pair_slice == PAPER_SLICE else f"-{board.pair_slice}"
    return "" if k == 0 else f"-{board.split}-{board.version}{chosen}"


def _write_tables(board: Board, suffix: str, out: Path) -> list[tuple[str, str, dict[str, Path]]]:
    parts = []
    for name, table in (("main_table", tables.main_table(board)), ("long_horizon", tables.long_horizon_table(board))):
        files = {}
        for kind, (extension, render) in TABLE_FORMATS.items():
            files[kind] = Path("tables") / f"{name}{suffix}.{extension}"
            (out / files[kind]).parent.mkdir(parents=True, exist_ok=True)
            (out / files[kind]).write_text(render(table))
        parts.append((table.caption, tables.to_html(table), files))
    return parts


def _write_main_plots(board: Board, suffix: str, out: Path) -> list[Path]:
    made = [plots.category_bars(board, out / "plots" / f"categories{suffix}.png"),
            plots.tactile_gain_plot(plots.tactile_gains(board.boards), out / "plots" / f"tactile_gain{suffix}.png")]
    return [path.relative_to(out) for path in made if path is not None]


def _write_curves(boards: Sequence[RankedBoard], out: Path) -> dict[str, Path]:
    return {b.id: plots.success_curve(b, out / "plots" / f"success_{board_slug(b)}.png").relative_to(out)
            for b in boards}


def _write_videos(entry: Entry, folder: Path | None, out: Path, options: ReportOptions) -> list[EntryVideo]:
    chosen = video_episodes(entry, options.videos_per_entry)
    if folder is None:
        reason = (f"the pairs of benchmark {entry.benchmark_version} ({entry.split} split) are not here: "
                  "give their folder with --benchmark DIR")
        return [EntryVideo(k, None, reason) for k in chosen]
    made = []
    for k in chosen:
        path = Path("videos") / f"{page_name(entry).removesuffix('.html')}-{k}.mp4"
        done = [p for p in (path, path.with_suffix(GIF)) if (out / p).exists()]
        if done:  # made by an earlier run: an entry's episodes never change
            made.append(EntryVideo(k, done[0]))
            continue
        try:
            video = episode_video(entry.episodes[k], out / path, cell=options.cell,
                                  benchmark_version=entry.benchmark_version, directory=folder, gif=options.gif,
                                  mode=None if entry.split == Split.DEV else PRIVATE_MODE)
            made.append(EntryVideo(k, video.path.relative_to(out)))
        except VideoError as error:
            made.append(EntryVideo(k, None, str(error)))
    return made


def _video_progress(entry: Entry, videos: Sequence[EntryVideo]) -> str:
    written = sum(v.path is not None for v in videos)
    missing = [v.error for v in videos if v.path is None]
    return f"videos of {entry.id}: {written} written" + (f", {len(missing)} not: {missing[0]}" if missing else "")


def write_report(entries: Sequence[Entry], out: Path, options: ReportOptions = ReportOptions(),
                 on_progress: Callable[[str], None] | None = None) -> Path:
    """Tables, plots, videos and the site for `entries`; returns DIR/index.html."""
    say = on_progress or (lambda message: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    boards = ranked_boards(entries)
    mains = []
    for k, board in enumerate(main_boards(boards)):
        suffix = _suffix(k, board)
        section = MainSection(board, _write_tables(board, suffix, out), _write_main_plots(board, suffix, out))
        mains.append(section)
        say(f"main table of {board.split} {board.version} {board.pair_slice}: {len(board.tasks)} tasks x "
            f"{len(board.columns)} columns, {len(section.plots)} plots")
    curves = _write_curves(boards, out)
    say(f"{len(boards)} ranked boards, {len(curves)} success curves")
    folders = pair_folders(options.benchmarks)
    videos = {}
    for entry in (e for b in boards for e in b.entries):
        videos[entry.id] = _write_videos(entry, folders.get(entry.benchmark_version), out, options)
        say(_video_progress(entry, videos[entry.id]))
    return write_site(out, SiteContent(mains, boards, curves, plots.tactile_gains(boards), videos))
