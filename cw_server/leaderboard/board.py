"""Which entries are ranked together, and the tables that compare more than one task.

Ranked boards: one per (task, split, benchmark version, slice of pairs), exactly the boards
`cw results` prints, in its order and ranked by the same function
(`cw_client.shared.leaderboard.boards`, fed each entry's `ranking_row`): nothing else decides an
order on the site, so the site and the command line cannot disagree.

Main boards: the paper's task x column tables, one per (split, benchmark version, slice
of pairs), over the entries that played their task's complete slice (every pair of every
offset of the paper slice, or of the contact slice: `Entry.full`, the store's `full`).
A partial slice never enters one: a 2-pair run says far less than a 400-pair one, and 5
pairs at offset 12 are easier than all four offsets.
Where several entries of one task share a column (two point-cloud + force-field
checkpoints), the cell shows the best ranked of them on that task's board, as a
leaderboard shows each column's best; every entry keeps its row on its ranked board and
its own page.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from cw_client.shared import leaderboard
from cw_client.shared.leaderboard import PAPER_SLICE
from cw_client.shared.vocabulary import Split
from cw_server.leaderboard.entries import Column, Entry
from cw_server.tasks.registry import TASKS

OTHER_CATEGORY = "other"


def category_of(task: str) -> str:
    task_object = TASKS.get(task)
    return task_object.spec.category if task_object is not None else OTHER_CATEGORY


def task_order(task: str) -> tuple[int, str]:
    """Tasks in the registry's order (by category), unknown ones after them."""
    order = list(TASKS)
    return (order.index(task), task) if task in TASKS else (len(order), task)


@dataclass(frozen=True)
class RankedBoard:
    """The entries of one task scored on one slice, in rank order, with their competition
    ranks ("1, 1, 3") as `cw results` prints them."""

    info: dict[str, Any]  # the cw_client board without its entries: task, split, slice, offsets, ...
    entries: tuple[Entry, ...]
    ranks: tuple[int, ...]

    @property
    def task(self) -> str:
        return str(self.info["task"])

    @property
    def split(self) -> str:
        return str(self.info["split"])

    @property
    def version(self) -> str:
        return str(self.info["benchmark_version"])

    @property
    def full(self) -> bool:
        return bool(self.info["full"])

    @property
    def pair_slice(self) -> str:
        return str(self.info.get("pair_slice", PAPER_SLICE))

    @property
    def offsets(self) -> tuple[int, ...]:
        """The slice's goal offsets in increasing order (cw_client.shared.leaderboard's board)."""
        return tuple(self.info["offsets"])

    @property
    def id(self) -> str:
        return leaderboard.board_id(self.info)

    @property
    def title(self) -> str:
        return leaderboard.board_title(self.info)


def ranked_boards(entries: Sequence[Entry]) -> list[RankedBoard]:
    """Every board of `entries`, of every split, in `cw results --split all`'s order."""
    by_id = {e.id: e for e in entries}
    if len(by_id) != len(entries):
        raise ValueError("entry ids must be unique: each is a job of the store")
    found = []
    for board in leaderboard.boards([e.ranking_row() for e in entries], split=None):
        rows = board.pop("entries")
        found.append(RankedBoard(board, tuple(by_id[r["job"]] for r in rows), tuple(int(r["rank"]) for r in rows)))
    return found


@dataclass(frozen=True)
class Board:
    """A main board: the complete-split boards of one split and benchmark version laid out
    as the paper's tables, task rows (by category), columns and cells."""

    split: str
    version: str
    pair_slice: str
    boards: tuple[RankedBoard, ...]  # one per task, in task order
    columns: tuple[Column, ...]
    cells: dict[tuple[str, str], Entry]  # (task, column label) -> the cell's entry

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(b.task for b in self.boards)

    @property
    def offsets(self) -> tuple[int, ...]:
        return self.boards[0].offsets

    @property
    def entries(self) -> tuple[Entry, ...]:
        return tuple(e for b in self.boards for e in b.entries)

    def cell(self, task: str, column: Column) -> Entry | None:
        return self.cells.get((task, column.label))

    def categories(self) -> list[tuple[str, list[str]]]:
        """(category, its tasks) in the order the rows run."""
        grouped: dict[str, list[str]] = {}
        for task in self.tasks:
            grouped.setdefault(category_of(task), []).append(task)
        return list(grouped.items())

    def describe(self) -> str:
        chosen = "" if self.pair_slice == PAPER_SLICE else f" of the {self.pair_slice} slice"
        return (f"split {self.split}, benchmark {self.version}, every pair{chosen} of every goal offset "
                f"({'/'.join(map(str, self.offsets))}) of each task")


def main_boards(boards: Iterable[RankedBoard]) -> list[Board]:
    """One main board per (split, benchmark version, slice) with complete-slice entries: the
    dev split first, the paper slice before the others, then the one with most entries."""
    groups: dict[tuple[str, str, str], list[RankedBoard]] = {}
    for board in boards:
        if board.full:
            groups.setdefault((board.split, board.version, board.pair_slice), []).append(board)
    made = []
    for (split, version, pair_slice), members in groups.items():
        members.sort(key=lambda b: task_order(b.task))
        cells: dict[tuple[str, str], Entry] = {}
        columns: dict[str, Column] = {}
        for board in members:
            for entry in board.entries:  # in rank order: the first entry of a cell is its best
                column = entry.column
                columns.setdefault(column.label, column)
                cells.setdefault((board.task, column.label), entry)
        made.append(Board(split, version, pair_slice, tuple(members),
                          tuple(sorted(columns.values(), key=lambda c: c.order)), cells))
    return sorted(made, key=lambda b: (b.split != Split.DEV, b.pair_slice != PAPER_SLICE, -len(b.entries), b.split,
                                       b.version, b.pair_slice))
