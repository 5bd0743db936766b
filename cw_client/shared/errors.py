"""Typed protocol errors, one class per google.rpc-style code.

The server raises these to answer a request with `ok: false`; the client raises the same
classes when such a reply arrives, so `except NotFound:` works on both sides of the wire.
"""
from __future__ import annotations


class ProtocolError(Exception):
    """A request that failed with a protocol error code; `retryable` tells a client
    whether the same request may succeed later unchanged, `retry_after_s` (quota refusals
    only, else None) after how many seconds it may."""

    code = "UNKNOWN"
    retryable = False

    def __init__(self, message: str, *, retryable: bool | None = None, retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.retry_after_s = retry_after_s
        if retryable is not None:
            self.retryable = retryable

    def to_wire(self) -> dict:
        wire = {"code": self.code, "message": self.message, "retryable": bool(self.retryable)}
        if self.retry_after_s is not None:
            wire["retry_after_s"] = float(self.retry_after_s)
        return wire


class InvalidArgument(ProtocolError):
    """The request itself is wrong (type, shape, range, missing field): fix it, do not retry."""
    code = "INVALID_ARGUMENT"


class NotFound(ProtocolError):
    """A named task, session, upload or job does not exist (or has expired)."""
    code = "NOT_FOUND"


class FailedPrecondition(ProtocolError):
    """The request is well formed but the state forbids it (stepping before reset or after done,
    a different protocol major version, a result of an unfinished job)."""
    code = "FAILED_PRECONDITION"


class ResourceExhausted(ProtocolError):
    """A limit or quota is reached (sessions, uploads, jobs, message or upload size); may
    succeed later."""
    code = "RESOURCE_EXHAUSTED"
    retryable = True


class Unimplemented(ProtocolError):
    """The server does not know this op."""
    code = "UNIMPLEMENTED"


class Internal(ProtocolError):
    """A server-side failure (a crashed simulation worker); the session, if any, is gone."""
    code = "INTERNAL"


class Unavailable(ProtocolError):
    """The server is shutting down or did not answer; retrying later may work."""
    code = "UNAVAILABLE"
    retryable = True


class DeadlineExceeded(ProtocolError):
    """No reply within the client's timeout after all retries (raised client-side only)."""
    code = "DEADLINE_EXCEEDED"
    retryable = True


class Cancelled(ProtocolError):
    """The job was cancelled."""
    code = "CANCELLED"


class ReplyEvicted(ProtocolError):
    """A retry (a request id the server answered before) whose reply the server no longer
    keeps: the first request ran, or may have, and this one was not run again. Unlike every
    other code, it says nothing of the first request's outcome: read the state it may have
    changed (ping, job_status, results) and go on with new requests and new ids."""
    code = "REPLY_EVICTED"


ERROR_CLASSES: dict[str, type[ProtocolError]] = {
    cls.code: cls for cls in (InvalidArgument, NotFound, FailedPrecondition, ResourceExhausted,
                              Unimplemented, Internal, Unavailable, DeadlineExceeded, Cancelled, ReplyEvicted)
}


def error_from_wire(error: dict) -> ProtocolError:
    """The typed exception for a reply's `error` map (unknown codes give ProtocolError)."""
    code = str(error.get("code", "UNKNOWN"))
    cls = ERROR_CLASSES.get(code, ProtocolError)
    after = error.get("retry_after_s")
    exc = cls(str(error.get("message", "")), retryable=bool(error.get("retryable", cls.retryable)),
              retry_after_s=float(after) if isinstance(after, (int, float)) and not isinstance(after, bool) else None)
    if cls is ProtocolError:
        exc.code = code
    return exc
