"""The reply cache that makes retries safe: a repeated request id gets the first answer.

Keyed by (session, id) with "" for session-less ops. An entry is "in flight" until its
reply is known; a duplicate arriving meanwhile is parked and answered with that reply.
The request's op and body are fingerprinted, so reusing an id for another request is an
error instead of silently returning an unrelated answer.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field

import msgpack
import numpy as np

from cw_client.errors import InvalidArgument

SESSION_REPLIES = 16  # per session: observations make replies large, retries need only the latest
SESSIONLESS_REPLIES = 1024
ENDED_SESSIONS = 256  # reply tables kept after a session ends, so a retried `close` gets its record


def _canonical(value):
    if isinstance(value, dict):
        return [[k, _canonical(value[k])] for k in sorted(value)]
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, np.ndarray):
        return [value.dtype.str, list(value.shape), value.tobytes()]
    return value


def fingerprint(op: str, body: dict) -> bytes:
    """Digest of what a request asks, independent of map key order."""
    return hashlib.sha256(msgpack.packb([op, _canonical(body)], use_bin_type=True)).digest()


@dataclass
class Entry:
    fingerprint: bytes
    frame: bytes | None = None  # None while in flight
    waiters: list = field(default_factory=list)  # reply routes parked until the frame is known


class ReplyCache:
    def __init__(self) -> None:
        self._tables: dict[str, OrderedDict[object, Entry]] = {}
        self._ended: OrderedDict[str, None] = OrderedDict()

    def lookup(self, session: str, request_id, digest: bytes) -> Entry | None:
        """The entry of an earlier identical request, None for a new one; InvalidArgument if
        the id was used for a different request."""
        entry = self._tables.get(session, OrderedDict()).get(request_id)
        if entry is not None and entry.fingerprint != digest:
            raise InvalidArgument(f"request id {request_id!r:.60} was already used for a different request")
        return entry

    def begin(self, session: str, request_id, digest: bytes) -> Entry:
        table = self._tables.setdefault(session, OrderedDict())
        entry = table[request_id] = Entry(digest)
        limit = SESSIONLESS_REPLIES if session == "" else SESSION_REPLIES
        while len(table) > limit:
            oldest_id, oldest = next(iter(table.items()))
            if oldest.frame is None:  # never evict a request still in flight
                break
            del table[oldest_id]
        return entry

    def retire_session(self, session: str) -> None:
        """The session ended: keep its replies for retries of its last requests (a lost
        `close` reply), dropping the oldest ended session's table beyond ENDED_SESSIONS."""
        self._ended[session] = None
        while len(self._ended) > ENDED_SESSIONS:
            oldest, _ = self._ended.popitem(last=False)
            self._tables.pop(oldest, None)
