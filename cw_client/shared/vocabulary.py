"""The words server and client share for what is scored and on which pairs: named once.

A *submission kind* says who chose an entry's actions: a checkpoint (a world model the
server plans with), a built-in baseline (`cw-server batch`), or a stream (a client's
policy sent them, episode by episode). A *split* is a partition of the benchmark's pairs:
the public `dev` split that ships, or a private `test` split that never leaves its server.
Demonstration datasets are partitioned too, into train and held-out seed ranges; those
are *partitions* (cw_server.data.partitions), so "split" always means benchmark pairs.

Both are StrEnums: a member is the very string that travels, is stored in the results
store and is written into summaries, so everything written before still reads the same.
The results store's CHECK, the batch, the leaderboard and the client all take their
words from here, so none of them can know a kind or split the others do not.
"""
from __future__ import annotations

from enum import StrEnum


class SubmissionKind(StrEnum):
    """Who chose the actions of a scored entry."""

    CHECKPOINT = "checkpoint"  # a world model: the server plans with it
    BASELINE = "baseline"  # a built-in policy, scored by `cw-server batch`
    STREAM = "stream"  # a client's policy: a scored run the server recorded, or a practice run


SUBMISSION_KINDS: tuple[str, ...] = tuple(kind.value for kind in SubmissionKind)
# `play_benchmark` summaries written before the kinds were one vocabulary say "action_stream"
_OLD_KIND_SPELLINGS = {"action_stream": SubmissionKind.STREAM}


def submission_kind(value: str) -> SubmissionKind:
    """The kind VALUE names, in today's spelling or an older summary's; ValueError otherwise."""
    if value in _OLD_KIND_SPELLINGS:
        return _OLD_KIND_SPELLINGS[value]
    if value not in SUBMISSION_KINDS:
        raise ValueError(f"submission kind must be one of {SUBMISSION_KINDS}; got {value!r}")
    return SubmissionKind(value)


class Split(StrEnum):
    """A partition of the benchmark's pairs; a row or summary that names none is `dev`
    (everything scored before splits existed played the shipped pairs)."""

    DEV = "dev"
    TEST = "test"


SPLITS: tuple[str, ...] = tuple(split.value for split in Split)
