"""The reply cache that makes retries safe: a repeated request id gets the first answer.

Entries live in tables: one per session (its token) and one per client for session-less
ops. Every table belongs to a client (the user under authentication, else the connection's
routing id); a session's table belongs to the client whose request first named it. An
entry is "in flight" until its reply is known; a duplicate arriving meanwhile is parked and
answered with that reply. The request's op and body are fingerprinted, so reusing an id for
another request is an error instead of silently returning an unrelated answer.

Who may evict what (docs/protocol.md section 4):

- a client holds at most `client_bytes`, its quota of the bound; over it its own oldest
  replies go (older ones before each of its tables' newest), so one client's traffic never
  evicts another's entries;
- all clients together hold at most `max_bytes`; over it, the entries of clients idle for
  longer than `idle_s` go first (a retry comes within seconds, and their sessions are
  reaped by then), then the storing client's own. A client that is new while the cache is
  full of active clients' replies is not admitted (`CacheFull`): the router refuses its
  request (RESOURCE_EXHAUSTED) rather than answer it without a way to answer its retry;
- per table a count: SESSION_REPLIES per session, CLIENT_REPLIES per client table; an
  ended session keeps only its newest reply (the `close` a client may retry), and a client
  keeps its ENDED_SESSIONS most recently ended sessions.

An entry evicted by its client's own traffic leaves its id behind (the last TOMBSTONES per
client): a retry of it is REPLY_EVICTED (`ReplyEvicted`) instead of running a second time.

The bytes counted are the real memory: each entry counts its frame and id objects and
ENTRY_BYTES of bookkeeping (the Entry, its fingerprint, its slots in the table's and the
client's ordered dicts), and tables, clients and evicted ids count theirs (measured with
tracemalloc: tests/service/test_reply_cache_clients.py checks the counted size against it).
"""
from __future__ import annotations

import hashlib
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cw_client.shared.errors import InvalidArgument, ReplyEvicted
from cw_server.service.limits import brief

SESSION_REPLIES = 16  # per session: observations make replies large, retries need only the latest
CLIENT_REPLIES = 1024  # per client, session-less ops
ENDED_SESSIONS = 16  # per client: ended sessions whose last reply (normally the close record) is kept
TOMBSTONES = 1024  # per client: ids of evicted replies, answered REPLY_EVICTED
MAX_BYTES = 256 * 1024 * 1024
CLIENT_BYTES = 32 * 1024 * 1024
IDLE_S = 600.0

# Bookkeeping bytes beyond the frame and id objects (CPython 3.11, 64-bit; tracemalloc):
ENTRY_BYTES = 350  # the Entry (slots), its 32-byte fingerprint, a slot in its table's and its client's dicts
TOMBSTONE_BYTES = 170  # the (table, id) tuple and its slot in the client's dict
TABLE_BYTES = 350  # a Table and its ordered dict, its slots in the cache's and its client's dicts
CLIENT_RECORD_BYTES = 800  # a Client, its four dicts, its slot in the cache's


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


class CacheFull(Exception):
    """A new client cannot be admitted: the cache is full of active clients' replies."""

    def __init__(self, retry_after_s: float) -> None:
        super().__init__(f"the reply cache is full; retry after {retry_after_s:.0f} s")
        self.retry_after_s = retry_after_s


@dataclass(eq=False, slots=True)
class Entry:
    fingerprint: bytes
    frame: bytes | None = field(default=None, repr=False)  # None while in flight
    waiters: list | None = None  # reply routes parked until the frame is known
    table: Table | None = field(default=None, repr=False)  # while the cache holds it; None if never cached or evicted
    request_id: str | int | None = None
    audit: tuple | None = None  # (user, op, request) to write to the audit log with the reply
    size: int = 0  # bytes counted for it while cached


@dataclass(eq=False, slots=True)
class Client:
    """Whose entries these are: its quota, its tables and the ids of its evicted replies."""

    key: bytes
    touched: float
    bytes: int = 0
    tables: dict[str, Table] = field(default_factory=dict)
    completed: OrderedDict[Entry, None] = field(default_factory=OrderedDict)  # cached replies, oldest first
    tombstones: OrderedDict[tuple, int] = field(default_factory=OrderedDict)  # (table, id) -> bytes
    ended: OrderedDict[str, None] = field(default_factory=OrderedDict)  # its ended sessions, oldest first


@dataclass(eq=False, slots=True)
class Table:
    name: str
    client: Client
    limit: int
    owner: str | None  # the user whose requests fill it
    rows: OrderedDict = field(default_factory=OrderedDict)  # request id -> Entry, oldest first


class ReplyCache:
    def __init__(self, *, max_bytes: int = MAX_BYTES, client_bytes: int = CLIENT_BYTES, idle_s: float = IDLE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.max_bytes, self.client_bytes = max_bytes, min(client_bytes, max_bytes)
        self.idle_s, self.clock = idle_s, clock
        self._tables: dict[str, Table] = {}
        self._clients: OrderedDict[bytes, Client] = OrderedDict()  # the least recently active first
        self.bytes = 0

    # --- the router's questions ----------------------------------------------------------

    def lookup(self, table: str, request_id, digest: bytes) -> Entry | None:
        """The entry of an earlier identical request, None for a new one; InvalidArgument if
        the id was used for a different request, ReplyEvicted if its reply was evicted."""
        found = self._tables.get(table)
        if found is None:
            return None
        self._touch(found.client, self.clock())
        entry = found.rows.get(request_id)
        if entry is not None:
            if entry.fingerprint != digest:
                raise InvalidArgument(f"request id {brief(request_id)} was already used for a different request")
            return entry
        if (table, request_id) in found.client.tombstones:
            raise ReplyEvicted(f"request id {brief(request_id)} was answered before, but its reply is no longer "
                               "kept (the same client's newer replies took its room), so it is not run again; "
                               "read the state it changed (ping, job_status, results) and send new requests "
                               "with new ids")
        return None

    def owner(self, table: str) -> tuple[bool, str | None]:
        """(whether `table` exists, its owner): an ended session's replies stay its owner's."""
        found = self._tables.get(table)
        return found is not None, found.owner if found is not None else None

    # --- entries ---------------------------------------------------------------------------

    def begin(self, table: str, request_id, digest: bytes, *, session: bool, client: bytes,
              owner: str | None = None) -> Entry:
        """A new in-flight entry in `table` (a session's table when `session`), charged to the
        table's client (`client` for a new table); CacheFull when `client` is new and the
        cache has no room for it."""
        now = self.clock()
        found = self._tables.get(table)
        if found is None:
            holder = self._clients.get(client) or self._admit(client, now)
            found = self._tables[table] = holder.tables[table] = Table(
                table, holder, SESSION_REPLIES if session else CLIENT_REPLIES, owner)
            self._charge(holder, TABLE_BYTES + sys.getsizeof(table))
        holder = found.client
        self._touch(holder, now)
        stale = found.rows.get(request_id)
        if stale is not None:
            self._evict(stale, tombstone=False)
        entry = Entry(digest, table=found, request_id=request_id, size=ENTRY_BYTES + sys.getsizeof(request_id))
        found.rows[request_id] = entry
        self._charge(holder, entry.size)
        while len(found.rows) > found.limit:
            oldest = next(iter(found.rows.values()))
            if oldest.frame is None:  # never evict a request still in flight
                break
            self._evict(oldest, tombstone=True)
        return entry

    def store(self, entry: Entry, frame: bytes) -> None:
        """The reply of `entry` is known: keep it within its client's quota and the bound."""
        entry.frame = frame
        found = entry.table
        if found is None or entry in found.client.completed:
            return  # never cached (an unknown session), evicted while in flight, or stored already
        holder = found.client
        size = sys.getsizeof(frame)
        entry.size += size
        self._charge(holder, size)
        holder.completed[entry] = None
        while holder.bytes > self.client_bytes and self._evict_own(holder, tombstones=True):
            pass
        if self.bytes > self.max_bytes:  # other clients' replies fill the cache: this client's own go
            self._reclaim(self.clock(), 0, keep=holder)
            while self.bytes > self.max_bytes and self._evict_own(holder, tombstones=False):
                pass

    def retire_session(self, table: str) -> None:
        """The session ended: keep its newest reply for a retried last request (a lost
        `close` reply), dropping its client's oldest ended session beyond ENDED_SESSIONS.
        Nothing of it needs an evicted id: every request on an ended session is NOT_FOUND."""
        found = self._tables.get(table)
        if found is None:
            return
        answered = [e for e in found.rows.values() if e.frame is not None]
        keep = answered[-1] if answered else None
        for entry in list(found.rows.values()):
            if entry is not keep:
                self._evict(entry, tombstone=False)
        holder = found.client
        holder.ended[table] = None
        while len(holder.ended) > ENDED_SESSIONS:
            self._drop_table(next(iter(holder.ended)))

    # --- bookkeeping -------------------------------------------------------------------------

    def _charge(self, holder: Client, size: int) -> None:
        holder.bytes += size
        self.bytes += size

    def _touch(self, holder: Client, now: float) -> None:
        holder.touched = now
        self._clients.move_to_end(holder.key)

    def _admit(self, key: bytes, now: float) -> Client:
        need = CLIENT_RECORD_BYTES + TABLE_BYTES + 2 * ENTRY_BYTES
        self._reclaim(now, need)
        if self.bytes + need > self.max_bytes:
            oldest = next(iter(self._clients.values()), None)
            wait = oldest.touched + self.idle_s - now if oldest is not None else 1.0
            raise CacheFull(max(1.0, wait))
        holder = self._clients[key] = Client(key, now)
        self._charge(holder, CLIENT_RECORD_BYTES + sys.getsizeof(key))
        return holder

    def _reclaim(self, now: float, need: int, keep: Client | None = None) -> None:
        """Drop the clients idle for longer than idle_s, the least recently active first,
        until `need` more bytes fit."""
        while self.bytes + need > self.max_bytes and self._clients:
            oldest = next(iter(self._clients.values()))
            if oldest is keep or oldest.touched > now - self.idle_s:
                return
            self._drop_client(oldest)

    def _evict_own(self, holder: Client, *, tombstones: bool) -> bool:
        """Free some of the client's bytes: its oldest reply that is not its table's newest,
        else (with `tombstones`) its oldest evicted id, else its oldest reply; False when
        nothing is left. Every eviction frees more than the evicted id costs."""
        newest = None
        for entry in holder.completed:
            assert entry.table is not None
            if entry.request_id != next(reversed(entry.table.rows)):
                self._evict(entry, tombstone=True)
                return True
            newest = newest or entry
        if tombstones and holder.tombstones:
            self._charge(holder, -holder.tombstones.popitem(last=False)[1])
            return True
        if newest is not None:
            self._evict(newest, tombstone=True)
            return True
        return False

    def _evict(self, entry: Entry, *, tombstone: bool) -> None:
        found = entry.table
        if found is None:
            return
        holder = found.client
        found.rows.pop(entry.request_id, None)
        holder.completed.pop(entry, None)
        self._charge(holder, -entry.size)
        entry.table, entry.size = None, 0
        if tombstone:
            key = (found.name, entry.request_id)
            holder.tombstones[key] = cost = TOMBSTONE_BYTES + sys.getsizeof(entry.request_id)
            self._charge(holder, cost)
            while len(holder.tombstones) > TOMBSTONES:
                self._charge(holder, -holder.tombstones.popitem(last=False)[1])

    def _drop_table(self, table: str) -> None:
        found = self._tables.pop(table, None)
        if found is None:
            return
        for entry in list(found.rows.values()):
            self._evict(entry, tombstone=False)
        holder = found.client
        holder.tables.pop(table, None)
        holder.ended.pop(table, None)
        self._charge(holder, -(TABLE_BYTES + sys.getsizeof(table)))

    def _drop_client(self, holder: Client) -> None:
        for table in list(holder.tables):
            self._drop_table(table)
        self.bytes -= holder.bytes
        holder.bytes = 0
        holder.tombstones.clear()
        del self._clients[holder.key]
