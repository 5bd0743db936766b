"""From a checked request to its handler: the reply cache first, then the op table.

A connection with more unread reply bytes than the outbox allows is refused before anything
else (outbox.py). A request id seen before (in the caller's table, or its session's) gets
the first answer (replies.py), or REPLY_EVICTED when that answer is no longer kept; a
session token belongs to its owner, so another user's session is answered as an unknown
one. A new request gets a cache entry first: when the cache cannot admit its client, a
read-only op is answered without one and any other is refused (RESOURCE_EXHAUSTED), since
its retry could not be answered without running it twice. Otherwise the op's entry (ops.py)
checks the body, an op that takes resources is refused while the disk is full (audit.py),
and its handler runs:
an inline handler returns the reply body, a deferred one hands the request to a worker
process that completes it later. Every handler error becomes the request's error reply,
typed when it is a ProtocolError or a full or failing disk (disk.py) and INTERNAL when it
is a bug; none reaches the loop.
"""
from __future__ import annotations

import logging
from collections.abc import Callable

from cw_client.shared.errors import (
    Internal,
    InvalidArgument,
    ProtocolError,
    ResourceExhausted,
    Unavailable,
    Unimplemented,
)
from cw_client.shared.protocol import pack, reply_error, reply_ok
from cw_server.service.access import Caller, may_see
from cw_server.service.audit import AUDITED, NEEDS_ROOM
from cw_server.service.disk import disk_error
from cw_server.service.intake import Route
from cw_server.service.limits import brief
from cw_server.service.ops import Op
from cw_server.service.outbox import Outbox
from cw_server.service.replies import CacheFull, Entry, ReplyCache, fingerprint
from cw_server.service.sessions import Sessions

log = logging.getLogger("cw_server.service")


class Router:
    """The op table and the one answer per request."""

    def __init__(self, outbox: Outbox, replies: ReplyCache, sessions: Sessions, *,
                 stopping: Callable[[], bool]) -> None:
        self.outbox, self.replies, self.sessions, self.stopping = outbox, replies, sessions, stopping
        self.table: dict[str, Op] = {}

    def install(self, ops: dict[str, Op]) -> None:
        """Add a group's ops (docs/protocol.md section 5); an op is implemented once."""
        twice = sorted(set(ops) & set(self.table))
        if twice:
            raise ValueError(f"ops {twice} are already implemented")
        self.table.update(ops)

    @property
    def ops(self) -> list[str]:
        """The implemented op names, as hello and an unknown op's error list them."""
        return sorted(self.table)

    def dispatch(self, route: Route, request: dict, caller: Caller) -> None:
        """Answer `request` exactly once: from the cache, with a refusal, or by its handler."""
        try:
            entry = self._entry(route, request, caller)
        except Exception as error:  # a bug before the handler: still the request's one reply
            log.exception("routing op %s failed", brief(request["op"]))
            self.outbox.refuse(route, request["id"], Internal(f"{type(error).__name__}: {error}"))
            return
        if entry is not None:
            self._handle(route, request, entry, caller)

    def _entry(self, route: Route, request: dict, caller: Caller) -> Entry | None:
        """The new request's cache entry, or None when it was answered here: a refusal, or
        the first answer of a retry."""
        unread = self.outbox.unread(route)
        if unread >= self.outbox.max_unread:
            self.outbox.refuse(route, request["id"], ResourceExhausted(
                f"{unread} bytes of replies to this connection are unread (at most {self.outbox.max_unread} may "
                "wait): read them, then send this request again"))
            return None
        token = request["session"]
        session = self.sessions.lookup(token) if token is not None else None
        if session is not None and not may_see(caller, session.owner):
            session = None  # another user's session: answered as an unknown one
        key = token if token is not None else caller.cache_table
        ended, owner = self.replies.owner(key) if token is not None and session is None else (False, None)
        readable = token is None or session is not None or (ended and may_see(caller, owner))
        try:
            digest = fingerprint(request["op"], request["body"])
            entry = self.replies.lookup(key, request["id"], digest) if readable else None
        except ProtocolError as error:
            self.outbox.refuse(route, request["id"], error)
            return None
        if entry is not None:  # a retry: the first answer, now or when it is known
            self.outbox.answer_retry(entry, route)
            return None
        if self.stopping():
            self.outbox.refuse(route, request["id"], Unavailable("the server is shutting down"))
            return None
        if token is not None and session is None:  # an unknown session: answered, but no table kept
            return Entry(digest)  # for a token anyone can invent
        try:
            return self.replies.begin(key, request["id"], digest, session=token is not None, client=caller.client,
                                      owner=caller.user)
        except CacheFull as full:
            found = self.table.get(request["op"])
            if found is not None and not found.read_only:
                self.outbox.refuse(route, request["id"], ResourceExhausted(
                    "the reply cache is full of other clients' recent replies, so a retry of this request could "
                    "not be answered; retry later", retry_after_s=full.retry_after_s))
                return None
            return Entry(digest)  # a read-only op (or an unknown one): answered, its reply not kept

    def _handle(self, route: Route, request: dict, entry: Entry, caller: Caller) -> None:
        op = request["op"]
        if op in AUDITED:
            entry.audit = (caller.user, op, request)
        try:
            entry_of_op = self.table.get(op)
            if entry_of_op is None:
                raise Unimplemented(f"unknown op {brief(op)}; this server implements {self.ops}")
            entry_of_op.check_body(op, request["body"])
            if entry_of_op.session and request["session"] is None:
                raise InvalidArgument("this op needs the 'session' field of the envelope")
            if op in NEEDS_ROOM:
                self.outbox.audit.check_room()
            if entry_of_op.replies_later:
                entry_of_op.handler(route, request, entry, caller)
                return
            body = entry_of_op.handler(request, caller)
            self.outbox.complete(entry, route, pack(reply_ok(request["id"], body)))
        except ProtocolError as error:
            self.outbox.complete(entry, route, pack(reply_error(request["id"], error.to_wire())))
        except Exception as error:  # a full or failing disk is the request's error; a bug must not kill the server
            problem = disk_error(error, f"what {brief(op)} changes")
            if problem is None:
                log.exception("op %s failed", op)
                problem = Internal(f"{type(error).__name__}: {error}")
            self.outbox.complete(entry, route, pack(reply_error(request["id"], problem.to_wire())))
