"""Leaderboards that rank only what can be compared.

Two success rates are comparable only when they were measured on the same pairs: the same
split, benchmark version, task, goal offsets and pairs (a 2-pair, offset-12-only run is
easier than a full four-offset one and says far less). So rows of the `results` op are
grouped into boards by exactly that (`slice` is the server's digest of which pairs were
played), and each board is ranked on its own. Boards on the full split (every pair of
every offset, `full`) come first; boards on a partial slice are listed apart, after them.
Every job is its own entry: a name submitted twice appears twice, nothing is replaced.
`boards` is the one ranking: `cw results` prints it and the leaderboard site
(cw_server.leaderboard) lays out exactly these boards, in this order, so the two cannot
disagree; `slice_id` is the one name of a slice, the store's and the site's.

Ranks are competition ranks ("1, 1, 3") on (success, hard-pair success): equal numbers get
the same rank. Beside them each row shows the 95 % episode-clustered bootstrap interval of
its success (`cw_client.shared.intervals`: pairs of different offsets share held-out episodes)
and its success on contact pairs (those the reach oracle fails; "-" where the pairs carry
no label). Rows of servers from before the results store lack the slice fields; they
are listed on a board of their own, as a partial slice of unknown extent.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from cw_client.shared.vocabulary import Split, SubmissionKind

OFFSET_COLUMNS = ("12", "24", "36", "48")
PAPER_SLICE = "paper"  # the benchmark's default pair slice (cw_server.data.pairs), what rows without one played
CSV_FIELDS = ("task", "split", "benchmark_version", "slice", "full", "offsets", "pairs", "rank", "name", "kind",
              "owner", "modalities", "success_rate", "success_low", "success_high", "hard_success_rate",
              "contact_success_rate",
              *(f"success_{o}" for o in OFFSET_COLUMNS), "seeds", "episodes", "content_hash", "checkpoint_sha256",
              "job", "finished")


def slice_id(pairs: Mapping[Any, Sequence[int]]) -> str:
    """A short digest of exactly which pairs were played ({offset: wire pair indices}): offsets
    and pairs in sorted order, so the order they were played in does not make another slice."""
    canonical = {str(int(o)): sorted(int(i) for i in v) for o, v in sorted(pairs.items(), key=lambda kv: int(kv[0]))}
    return hashlib.sha256(json.dumps(canonical).encode()).hexdigest()[:12]


def board_id(board: Mapping[str, Any]) -> str:
    """A board's name, unique among boards: task/split/version/slice (the site marks each
    board's table with it, so a browser test can find the board again)."""
    return "/".join(str(board[k]) for k in ("task", "split", "benchmark_version", "slice"))


def _board_key(row: dict) -> tuple:
    return (row.get("split", Split.DEV), row.get("benchmark_version") or "?", row["task"], row.get("slice") or "?")


def _slice_fields(row: dict) -> dict[str, Any]:
    """A board's offsets and pairs per offset, in increasing offset order: a board is a slice,
    whichever order its first entry played the offsets in."""
    offsets, pairs = row.get("offsets"), row.get("pairs")
    return {"offsets": None if offsets is None else sorted(int(o) for o in offsets),
            "pairs": None if pairs is None else dict(sorted(pairs.items(), key=lambda kv: int(kv[0])))}


def _rank_key(row: dict) -> tuple[float, float]:
    hard = row.get("hard_success_rate")
    return (-float(row["success_rate"]), -1.0 if hard is None else -float(hard))


def _ranked(rows: list[dict]) -> list[dict]:
    rows = sorted(rows, key=lambda r: (*_rank_key(r), r.get("finished") or "", r["job"]))
    ranked, previous, rank = [], None, 0
    for position, row in enumerate(rows, 1):
        key = _rank_key(row)
        if key != previous:
            rank, previous = position, key
        ranked.append({**row, "rank": rank})
    return ranked


def boards(rows: Iterable[dict], *, split: str | None = Split.DEV, task: str | None = None) -> list[dict[str, Any]]:
    """Rows of the `results` op as ranked boards (see the module docstring); `split` and
    `task` filter (None: all)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        if (split is None or row.get("split", Split.DEV) == split) and (task is None or row["task"] == task):
            groups.setdefault(_board_key(row), []).append(row)
    result = []
    for (split_name, version, task_id, slice_name), members in groups.items():
        first = members[0]
        result.append({"task": task_id, "split": split_name, "benchmark_version": version, "slice": slice_name,
                       "full": bool(first.get("full", False)), **_slice_fields(first),
                       "pair_slice": first.get("pair_slice", PAPER_SLICE),
                       "entries": _ranked(members)})
    result.sort(key=lambda b: (not b["full"], b["task"], b["benchmark_version"], -sum((b["pairs"] or {}).values()),
                               b["slice"]))
    return result


def _pairs_text(pairs: dict | None) -> str:
    if not pairs:
        return "?"
    counts = set(pairs.values())
    if len(counts) == 1:
        count = counts.pop()
        return f"{count} pair{'' if count == 1 else 's'} per offset"
    return "pairs " + " ".join(f"{o}:{n}" for o, n in sorted(pairs.items(), key=lambda kv: int(kv[0])))


def _modalities_text(row: dict) -> str:
    return "+".join(row.get("modalities") or ()) or "-"


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _interval(row: dict) -> str:
    bounds = row.get("success_interval")
    return "-" if bounds is None else f"{100 * bounds[0]:.0f}-{100 * bounds[1]:.0f}%"


def board_title(board: dict) -> str:
    offsets = ",".join(str(o) for o in board["offsets"]) if board["offsets"] else "?"
    pair_slice = board.get("pair_slice", PAPER_SLICE)
    extent = ("full split" if pair_slice == PAPER_SLICE else "complete slice") if board["full"] else "partial slice"
    chosen = "" if pair_slice == PAPER_SLICE else f"{pair_slice} pairs  "
    return (f"{board['task']}  split {board['split']}  {board['benchmark_version']}  offsets {offsets}  "
            f"{chosen}{_pairs_text(board['pairs'])}  ({extent})")


def table(board_list: list[dict]) -> str:
    """Plain text: the full-split boards, then the partial slices under their own heading."""
    if not board_list:
        return "no finished results"
    lines: list[str] = []
    partial_heading = False
    for board in board_list:
        if not board["full"] and not partial_heading:
            lines += ["", "Partial slices: listed apart, each ranked only against runs of the same pairs"]
            partial_heading = True
        entries = board["entries"]
        name_width = max(20, *(len(e["name"][:32]) for e in entries))
        modality_width = max(10, *(len(_modalities_text(e)) for e in entries))
        lines += ["", board_title(board),
                  f"{'rank':>4}  {'name':<{name_width}} {'kind':<10} {'modalities':<{modality_width}} "
                  f"{'success':>8} {'interval':>8} {'hard':>7} {'contact':>7}"
                  + "".join(f"{'@' + o:>7}" for o in OFFSET_COLUMNS)
                  + f"  {'job':<18} finished"]
        for e in entries:
            per_offset = e.get("per_offset") or {}
            cells = "".join(f"{_percent(per_offset.get(o)):>7}" for o in OFFSET_COLUMNS)
            lines.append(f"{e['rank']:>4}  {e['name'][:32]:<{name_width}} {e.get('kind', 'checkpoint'):<10} "
                         f"{_modalities_text(e):<{modality_width}} {_percent(e['success_rate']):>8} "
                         f"{_interval(e):>8} {_percent(e.get('hard_success_rate')):>7} "
                         f"{_percent(e.get('contact_success_rate')):>7}{cells}  {e['job']:<18} {e.get('finished')}")
    return "\n".join(lines[1:])


def to_csv(board_list: list[dict]) -> str:
    """One line per entry, with its board's fields and rank (CSV_FIELDS)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for board in board_list:
        for e in board["entries"]:
            per_offset = e.get("per_offset") or {}
            writer.writerow({
                "task": board["task"], "split": board["split"], "benchmark_version": board["benchmark_version"],
                "slice": board["slice"], "full": board["full"],
                "offsets": " ".join(str(o) for o in board["offsets"] or ()), "pairs": _pairs_text(board["pairs"]),
                "rank": e["rank"], "name": e["name"], "kind": e.get("kind", SubmissionKind.CHECKPOINT),
                "owner": e.get("owner"), "modalities": _modalities_text(e), "success_rate": e["success_rate"],
                "success_low": (e.get("success_interval") or [None, None])[0],
                "success_high": (e.get("success_interval") or [None, None])[1],
                "hard_success_rate": e.get("hard_success_rate"), "contact_success_rate": e.get("contact_success_rate"),
                **{f"success_{o}": per_offset.get(o) for o in OFFSET_COLUMNS},
                "seeds": " ".join(str(s) for s in e.get("seeds") or ()), "episodes": e.get("episodes"),
                "content_hash": e.get("content_hash"), "checkpoint_sha256": e.get("checkpoint_sha256"),
                "job": e["job"], "finished": e.get("finished")})
    return out.getvalue()
