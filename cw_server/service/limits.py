"""Size limits of what one request may ask for, and safe quoting of client values.

A job's cost grows with seeds x offsets x pairs: without caps one `submit` with
`seeds=range(10000)` asked for four million episodes. The caps are part of the server's
configuration and advertised in `hello`, so a client can stay within them.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TypeGuard

from cw_client.shared.errors import InvalidArgument

QUOTE_CHARS = 60


def brief(value: object, limit: int = QUOTE_CHARS) -> str:
    """A short, bounded repr of a client value for an error message. repr() of a large body
    would copy it all in the loop (then get truncated): containers and byte strings are
    described by type and size instead."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return f"<{len(value)} bytes>"
    if isinstance(value, (list, tuple, dict, set)):
        return f"<{type(value).__name__} of {len(value)}>"
    if isinstance(value, str) and len(value) > limit:
        return repr(value[:limit]) + "..."
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def is_int(value: object) -> TypeGuard[int]:
    """True for an int that is not a bool (JSON and msgpack keep the two apart; Python does not)."""
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class JobLimits:
    """Caps on one evaluation job; checked at `submit`, reported by `hello`."""

    max_seeds: int = 16
    max_pairs_per_offset: int = 100
    max_episodes: int = 1600

    def check(self, *, seeds: int, pairs_per_offset: int | None, episodes: int) -> None:
        if seeds > self.max_seeds:
            raise InvalidArgument(f"a job plays at most {self.max_seeds} seeds; got {seeds}")
        if pairs_per_offset is not None and not 1 <= pairs_per_offset <= self.max_pairs_per_offset:
            raise InvalidArgument(f"pairs_per_offset must be in [1, {self.max_pairs_per_offset}]; "
                                  f"got {pairs_per_offset}")
        if episodes > self.max_episodes:
            raise InvalidArgument(f"a job plays at most {self.max_episodes} episodes; this one asks for {episodes}")

    def to_wire(self) -> dict:
        return asdict(self)
