"""The way out: every reply frame leaves through here, once for its request and once for each
retry of it that arrived while it was being worked out.

`complete` is the one end of every request, inline or from a worker: the frame is stored in
the reply cache (replies.py) before it is sent, so a retry that crosses it gets the same
bytes, and a request the audit log follows (audit.py) is recorded with its outcome. Neither
can stop the reply: a failure there is logged and the frame still goes. A peer that is gone
costs a log line, never the loop.

What a client that never reads can pin is bounded: large replies go to ZeroMQ without a copy
and tracked, so the bytes ZeroMQ still holds for a connection are known; a connection holding
`max_unread` or more gets its further large replies withheld (kept in the cache for a retry,
as when ZeroMQ drops a message at its high-water mark) and its new requests refused by the
router (RESOURCE_EXHAUSTED, nothing run). Small replies are copied and bounded by the
socket's high-water mark in messages.

A tracker turns done a little after ZeroMQ wrote its message: pyzmq's garbage-collector
thread marks it, and that thread needs the GIL the loop holds. A client that read a reply
and sent its next request at once would find it still counted, so a connection at its
bound gets each of its replies awaited once, for at most `SETTLE_S`, before it is judged:
a reader passes within a few milliseconds, and a client that never reads costs the loop at
most `SETTLE_S` per large reply it was sent (which cost far more to make).

Under CURVE a routing id is chosen by the client, so another user can present alice's. The
server's socket then keeps the connection that holds it (ROUTER_HANDOVER is off: server.py;
libzmq ignores a second connection with that id until it reconnects after the holder left),
and a reply is keyed by its user as well as its routing id: it leaves only while the last
request read on that routing id came from the same user. A routing id another user sent on
since gets no reply of alice's (it stays cached, and her retry from her own connection gets it).
"""
from __future__ import annotations

import logging
import time
from collections import OrderedDict
from dataclasses import dataclass

import zmq

from cw_client.shared.errors import ProtocolError
from cw_client.shared.protocol import pack, reply_error
from cw_server.service.audit import AuditLog
from cw_server.service.intake import Route
from cw_server.service.replies import Entry, ReplyCache

log = logging.getLogger("cw_server.service")

ZERO_COPY_BYTES = 64 * 1024  # replies this large (observations) go to ZeroMQ without a copy, tracked
MAX_UNREAD_BYTES = 32 * 1024 * 1024
SETTLE_S = 0.1
MAX_SENDERS = 65_536  # routing ids whose last user is remembered (the least recently heard are forgotten)


@dataclass
class _Sent:
    """A large reply ZeroMQ may still hold."""

    tracker: zmq.MessageTracker
    size: int
    awaited: bool = False  # given its SETTLE_S once


class Outbox:
    """Sends replies on the server's ROUTER socket."""

    def __init__(self, socket: zmq.Socket, replies: ReplyCache, audit: AuditLog, *,
                 max_unread: int = MAX_UNREAD_BYTES) -> None:
        self.socket, self.replies, self.audit, self.max_unread = socket, replies, audit, max_unread
        self._unread: dict[bytes, list[_Sent]] = {}  # routing id -> its large replies ZeroMQ may hold
        self._senders: OrderedDict[bytes, str] = OrderedDict()  # routing id -> the user who last sent on it

    def arrived(self, route: Route) -> None:
        """A request was read from `route`: its routing id now answers to its user (under CURVE)."""
        if route.user is not None:
            self._senders[route.identity] = route.user
            self._senders.move_to_end(route.identity)
            if len(self._senders) > MAX_SENDERS:
                self._senders.popitem(last=False)

    def _someone_else(self, route: Route) -> bool:
        """True when another user sent on this routing id since `route`'s request was read."""
        return route.user is not None and self._senders.get(route.identity, route.user) != route.user

    def unread(self, route: Route) -> int:
        """Bytes of large replies to this connection that ZeroMQ still holds (not yet written
        to the connection: the peer is not reading); at the bound, each reply not yet awaited
        is given its SETTLE_S first (the module's docstring says why)."""
        held = self._held(route.identity)
        if held >= self.max_unread:
            deadline = time.monotonic() + SETTLE_S
            for sent in self._unread[route.identity]:
                if not sent.awaited:
                    sent.awaited = True
                    try:
                        sent.tracker.wait(max(0.0, deadline - time.monotonic()))
                    except zmq.NotDone:
                        pass
            held = self._held(route.identity)
        return held

    def _held(self, identity: bytes) -> int:
        pending = self._unread.get(identity)
        if not pending:
            return 0
        pending[:] = [sent for sent in pending if not sent.tracker.done]
        if not pending:
            del self._unread[identity]
        return sum(sent.size for sent in pending)

    def tidy(self) -> None:
        """Forget the sent replies of connections that sent nothing since (housekeeping)."""
        for identity in list(self._unread):
            self._held(identity)

    def send(self, route: Route, frame: bytes) -> None:
        """One frame to one peer, now; a peer that is gone, or holds `max_unread` bytes of
        replies it has not read, or now belongs to another user, keeps its reply cached for a retry."""
        if self._someone_else(route):
            log.warning("reply for user %s withheld: user %s sent on its routing id since", route.user,
                        self._senders[route.identity])
            return
        large = len(frame) >= ZERO_COPY_BYTES
        unread = self.unread(route) if large else 0
        if large and unread >= self.max_unread:
            log.info("reply of %d bytes withheld: the peer has not read %d bytes of replies", len(frame), unread)
            return
        try:
            parts = [route.identity, b"", frame] if route.delimited else [route.identity, frame]
            tracker = self.socket.send_multipart(parts, zmq.NOBLOCK, copy=not large, track=large)
        except zmq.ZMQError as error:
            log.info("reply not delivered: %s", error)
            return
        if large and tracker is not None and not tracker.done:
            self._unread.setdefault(route.identity, []).append(_Sent(tracker, len(frame)))

    def refuse(self, route: Route, request_id: str | int | None, error: ProtocolError) -> None:
        """An error reply that no cache entry stands for (the request never got one)."""
        self.send(route, pack(reply_error(request_id, error.to_wire())))

    def answer_retry(self, entry: Entry, route: Route) -> None:
        """A retry of a known request: its first answer now, or when that answer is known."""
        if entry.frame is not None:
            self.send(route, entry.frame)
        elif entry.waiters is None:
            entry.waiters = [route]
        else:
            entry.waiters.append(route)

    def complete(self, entry: Entry, route: Route, frame: bytes) -> None:
        """The answer to a request: cached, audited, sent to it and to its parked retries,
        whatever the cache or the audit log does."""
        try:
            self.replies.store(entry, frame)
        except Exception:  # a bug in the bookkeeping must not cost the reply
            entry.frame = frame
            log.exception("caching a reply failed")
        if entry.audit is not None:
            user, op, request = entry.audit
            entry.audit = None
            try:
                self.audit.reply(user, op, request, frame)
            except Exception:
                log.exception("auditing %s failed", op)
        self.send(route, frame)
        waiters, entry.waiters = entry.waiters, None
        for waiter in waiters or ():
            self.send(waiter, frame)
