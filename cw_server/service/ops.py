"""The server's op table: one entry per op (docs/protocol.md, section 5).

Each entry says which body fields the op accepts (anything else is refused, so a misspelt
option never silently falls back to a default), which of them it needs, whether it acts
on the envelope's session, and its handler: an inline handler returns the reply body at
once; a deferred one (`replies_later`) hands the request to a worker process and the reply
is sent when the worker answers.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cw_client.shared.errors import InvalidArgument


@dataclass(frozen=True)
class Op:
    handler: Callable
    fields: frozenset[str] = frozenset()
    required: frozenset[str] = frozenset()
    session: bool = False  # needs the envelope's `session`
    replies_later: bool = False  # handler(route, request, entry, caller) -> None; else (request, caller) -> body
    read_only: bool = False  # changes nothing: answered even when the reply cache cannot keep its reply

    def __post_init__(self) -> None:
        if not self.required <= self.fields:
            raise ValueError(f"required fields {sorted(self.required - self.fields)} are not fields of the op")

    def check_body(self, name: str, body: dict) -> None:
        """InvalidArgument for a field the op does not take or a required one missing."""
        unknown = set(body) - self.fields
        if unknown:
            raise InvalidArgument(f"{name} does not take {sorted(unknown)}; its fields are {sorted(self.fields)}")
        missing = self.required - set(body)
        if missing:
            raise InvalidArgument(f"{name} needs {sorted(missing)}")


def op(handler: Callable, fields: str = "", required: str = "", *, session: bool = False,
       replies_later: bool = False, read_only: bool = False) -> Op:
    """An entry with its fields written as space-separated names."""
    return Op(handler, frozenset(fields.split()), frozenset(required.split()), session, replies_later, read_only)
