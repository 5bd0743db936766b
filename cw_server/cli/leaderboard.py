"""`cw-server leaderboard` and `cw-server video`: reports from the results store of a state dir
(a server's finished jobs and what `cw-server batch` scored there).

Videos replay an entry's pairs: the shipped dev split's are always here; a private test
split's are where `--benchmark DIR` says (the folder `serve --benchmark` scores on), and
its videos are written readable by their owner only."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cw_client.shared.vocabulary import Split

DEFAULT_STATE_DIR = Path("cw_state")  # `cw-server serve`'s default


def _state_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--state-dir", type=Path, default=DEFAULT_STATE_DIR,
                        help=f"the server's state folder (default: {DEFAULT_STATE_DIR})")
    parser.add_argument("--benchmark", type=Path, action="append", default=[], metavar="DIR",
                        help="the pair folder of a private test split whose entries to film (repeatable); "
                             "the shipped dev split needs none")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _state_dir(parser)
    parser.add_argument("--out", type=Path, required=True, help="folder for the tables, plots, videos and site")
    parser.add_argument("--videos", type=int, default=2, help="rollout videos per entry (default: 2)")
    parser.add_argument("--published-only", action="store_true", help="only entries published for everyone")


def run(args: argparse.Namespace) -> int:
    from cw_server.leaderboard.report import ReportOptions, pair_folders, write_report
    from cw_server.leaderboard.store_entries import StoredEntryError, load_store
    from cw_server.paths import MissingAssetError

    if args.videos < 0:
        print("cw-server leaderboard: --videos must be >= 0", file=sys.stderr)
        return 2
    try:
        pair_folders(args.benchmark)  # a wrong --benchmark fails now, not after the tables
        loaded = load_store(args.state_dir, published_only=args.published_only)
    except (StoredEntryError, MissingAssetError) as error:
        print(f"cw-server leaderboard: {error}", file=sys.stderr)
        return 2
    for reason in loaded.skipped:
        print(f"skipped {reason}", file=sys.stderr)
    options = ReportOptions(videos_per_entry=args.videos, benchmarks=tuple(args.benchmark))
    index = write_report(loaded.entries, args.out, options,
                         on_progress=lambda message: print(message, file=sys.stderr, flush=True))
    print(f"{len(loaded.entries)} entries from {args.state_dir}: open {index}")
    return 0


def add_video_arguments(parser: argparse.ArgumentParser) -> None:
    _state_dir(parser)
    parser.add_argument("--job", required=True, help="a finished job's id")
    parser.add_argument("--episode", type=int, required=True, help="the episode's index in the job's records")
    parser.add_argument("--out", type=Path, required=True, help="the video file (.mp4; .gif without ffmpeg)")


def run_video(args: argparse.Namespace) -> int:
    from cw_server.leaderboard.report import pair_folders
    from cw_server.leaderboard.store_entries import StoredEntryError, stored_entry
    from cw_server.leaderboard.video import PRIVATE_MODE, VideoError, episode_video
    from cw_server.paths import MissingAssetError

    try:
        entry = stored_entry(args.state_dir, args.job)
        if not 0 <= args.episode < len(entry.episodes):
            raise VideoError(f"job {args.job} has episodes 0 to {len(entry.episodes) - 1}, not {args.episode}")
        folder = pair_folders(args.benchmark).get(entry.benchmark_version)
        if folder is None:
            raise VideoError(f"job {args.job} was scored on benchmark {entry.benchmark_version} ({entry.split} split), "
                             "whose pairs are not here: give their folder with --benchmark DIR")
        record = entry.episodes[args.episode]
        video = episode_video(record, args.out, benchmark_version=entry.benchmark_version, directory=folder,
                              gif=True if args.out.suffix == ".gif" else None,
                              mode=None if entry.split == Split.DEV else PRIVATE_MODE)
    except (StoredEntryError, VideoError, MissingAssetError) as error:
        print(f"cw-server video: {error}", file=sys.stderr)
        return 2
    outcome = "solved" if record["success"] else "not solved"
    print(f"wrote {video.path}: {video.frames} frames, {entry.task} pair {record['pair']} at offset "
          f"{record['offset']} ({outcome} in {record['steps']} steps)")
    return 0
