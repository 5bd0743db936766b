"""Who is asking, and what they may see.

Under CURVE authentication every request carries its user (the ZAP User-Id that
auth.py maps from the client's public key); without authentication all requests come
from the anonymous user None. Jobs, uploads and sessions record their owner; another
user's object is reported NOT_FOUND, exactly as one that does not exist, so that ids do
not reveal what others run. Admins see everything.
"""
from __future__ import annotations

from dataclasses import dataclass

from cw_client.shared.errors import InvalidArgument, NotFound
from cw_client.shared.protocol import MAX_ID_CHARS
from cw_server.service.limits import brief


@dataclass(frozen=True)
class Caller:
    user: str | None  # None: no authentication (loopback or --insecure)
    admin: bool
    client: bytes  # whose session-less replies these are: the user, else the routing id

    @property
    def cache_table(self) -> str:
        return f"c:{self.client.hex()}"


def may_see(caller: Caller, owner: str | None) -> bool:
    return caller.admin or caller.user == owner


def object_id(body: dict, field: str) -> str:
    """A body's `job` / `upload` id field: INVALID_ARGUMENT when missing, not a string or
    longer than any id (MAX_ID_CHARS: what gets logged and audited stays small)."""
    value = body.get(field)
    if not isinstance(value, str) or not 0 < len(value) <= MAX_ID_CHARS:
        raise InvalidArgument(f"{field} must be a string id of 1 to {MAX_ID_CHARS} characters; got {brief(value)}")
    return value


def owned(caller: Caller, owner: str | None, what: str, name: str) -> None:
    """NOT_FOUND for another user's object (the same answer as for a missing one)."""
    if not may_see(caller, owner):
        raise NotFound(f"no {what} {brief(name)}")
