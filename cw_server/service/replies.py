"""The reply cache that makes retries safe: a repeated request id gets the first answer.

Entries live in tables: one per session (its token) and one per client for session-less
ops (the user under authentication, else the connection's routing id), so a client can
neither see nor evict another client's replies. An entry is "in flight" until its reply
is known; a duplicate arriving meanwhile is parked and answered with that reply. The
request's op and body are fingerprinted, so reusing an id for another request is an error
instead of silently returning an unrelated answer.

The cache is bounded in bytes as well as entries: observation replies are megabytes, so a
count alone let ended sessions pile up gigabytes. Each table keeps at most `table_bytes`
(always its newest reply), all tables together at most `max_bytes`, the oldest replies
going first; an ended session keeps only its newest reply (the `close` a client may retry).
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from cw_client.errors import InvalidArgument
from cw_server.service.limits import brief

SESSION_REPLIES = 16  # per session: observations make replies large, retries need only the latest
CLIENT_REPLIES = 1024  # per client, session-less ops
ENDED_SESSIONS = 256  # ended sessions whose last reply (normally the close record) is kept
MAX_BYTES = 256 * 1024 * 1024
TABLE_BYTES = 64 * 1024 * 1024


def _feed(digest: hashlib._Hash, value) -> None:
    """Stream a canonical encoding of `value` into `digest` (map keys sorted; keys are str,
    scan_frame guarantees it), without building a copy of large bodies."""
    if isinstance(value, dict):
        digest.update(b"m%d:" % len(value))
        for key in sorted(value):
            _feed(digest, key)
            _feed(digest, value[key])
    elif isinstance(value, (list, tuple)):
        digest.update(b"l%d:" % len(value))
        for item in value:
            _feed(digest, item)
    elif isinstance(value, np.ndarray):
        digest.update(b"a%s%r:" % (value.dtype.str.encode(), value.shape))
        digest.update(np.ascontiguousarray(value).data)
    elif isinstance(value, (bytes, bytearray, memoryview)):
        digest.update(b"b%d:" % len(value))
        digest.update(value)
    elif isinstance(value, str):
        encoded = value.encode("utf-8", "surrogatepass")
        digest.update(b"s%d:" % len(encoded))
        digest.update(encoded)
    else:  # None, bool, int, float: repr is exact and short
        digest.update(b"v%s%s:" % (type(value).__name__.encode(), repr(value).encode()))


def fingerprint(op: str, body: dict) -> bytes:
    """Digest of what a request asks, independent of map key order."""
    digest = hashlib.sha256()
    _feed(digest, op)
    _feed(digest, body)
    return digest.digest()


@dataclass
class Entry:
    fingerprint: bytes
    frame: bytes | None = None  # None while in flight
    waiters: list = field(default_factory=list)  # reply routes parked until the frame is known
    key: tuple | None = None  # (table, request id) while the cache holds it; None if never cached
    audit: tuple | None = None  # (user, op, request) to write to the audit log with the reply


class ReplyCache:
    def __init__(self, *, max_bytes: int = MAX_BYTES, table_bytes: int = TABLE_BYTES) -> None:
        self.max_bytes, self.table_bytes = max_bytes, table_bytes
        self._tables: dict[str, OrderedDict[object, Entry]] = {}
        self._limits: dict[str, int] = {}
        self._owners: dict[str, str | None] = {}  # the user whose requests fill the table
        self._sizes: dict[str, int] = {}  # bytes of the completed replies per table
        self._completed: OrderedDict[tuple, int] = OrderedDict()  # (table, id) -> bytes, oldest first
        self._ended: OrderedDict[str, None] = OrderedDict()
        self.bytes = 0

    def lookup(self, table: str, request_id, digest: bytes) -> Entry | None:
        """The entry of an earlier identical request, None for a new one; InvalidArgument if
        the id was used for a different request."""
        entry = self._tables.get(table, {}).get(request_id)
        if entry is not None and entry.fingerprint != digest:
            raise InvalidArgument(f"request id {brief(request_id)} was already used for a different request")
        return entry

    def owner(self, table: str) -> tuple[bool, str | None]:
        """(whether `table` exists, its owner): an ended session's replies stay its owner's."""
        return table in self._tables, self._owners.get(table)

    def begin(self, table: str, request_id, digest: bytes, *, session: bool, owner: str | None = None) -> Entry:
        """A new in-flight entry in `table` (a session's table when `session`)."""
        rows = self._tables.setdefault(table, OrderedDict())
        self._limits.setdefault(table, SESSION_REPLIES if session else CLIENT_REPLIES)
        self._owners.setdefault(table, owner)
        entry = rows[request_id] = Entry(digest, key=(table, request_id))
        while len(rows) > self._limits[table]:
            oldest_id, oldest = next(iter(rows.items()))
            if oldest.frame is None:  # never evict a request still in flight
                break
            self._evict((table, oldest_id))
        return entry

    def store(self, entry: Entry, frame: bytes) -> None:
        """The reply of `entry` is known: keep it within the byte bounds."""
        entry.frame = frame
        if entry.key is None or entry.key in self._completed:
            return
        table = entry.key[0]
        if self._tables.get(table, {}).get(entry.key[1]) is not entry:
            return  # evicted while in flight
        self._completed[entry.key] = len(frame)
        self._sizes[table] = self._sizes.get(table, 0) + len(frame)
        self.bytes += len(frame)
        rows = self._tables[table]
        while self._sizes[table] > self.table_bytes and self._oldest_completed(rows) not in (None, entry.key[1]):
            self._evict((table, self._oldest_completed(rows)))
        while self.bytes > self.max_bytes and len(self._completed) > 1:
            self._evict(next(iter(self._completed)))

    @staticmethod
    def _oldest_completed(rows: OrderedDict):
        return next((request_id for request_id, e in rows.items() if e.frame is not None), None)

    def _evict(self, key: tuple) -> None:
        table, request_id = key
        rows = self._tables.get(table)
        if rows is None or request_id not in rows:
            return
        entry = rows.pop(request_id)
        entry.key = None
        size = self._completed.pop(key, None)
        if size is not None:
            self._sizes[table] -= size
            self.bytes -= size
        if not rows:
            self._drop_table(table)

    def _drop_table(self, table: str) -> None:
        for request_id in list(self._tables.get(table, ())):
            self._evict((table, request_id))
        self._tables.pop(table, None)
        self._limits.pop(table, None)
        self._owners.pop(table, None)
        self._sizes.pop(table, None)

    def retire_session(self, table: str) -> None:
        """The session ended: keep its newest reply for a retried last request (a lost
        `close` reply), dropping the oldest ended session's beyond ENDED_SESSIONS."""
        rows = self._tables.get(table)
        if rows is not None:
            for request_id in list(rows)[:-1]:
                self._evict((table, request_id))
        self._ended[table] = None
        while len(self._ended) > ENDED_SESSIONS:
            oldest, _ = self._ended.popitem(last=False)
            self._drop_table(oldest)
