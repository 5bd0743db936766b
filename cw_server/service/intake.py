"""From ROUTER frames to a checked request: framing, identity, bounded decoding.

Everything here runs in the socket loop on bytes anyone can send, so the work per frame is
bounded before any value is built (protocol.scan_frame: element count, nesting, str map
keys, no extension types), and nothing large is copied or repr'd. `receive` is the whole
way in: whatever the frames hold, it ends as a checked request or as the error reply that
answers them.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

from cw_client.shared.errors import InvalidArgument, ProtocolError
from cw_client.shared.protocol import check_request, decode_values, pack, reply_error, scan_frame, unpack_frame
from cw_server.service.access import Caller

log = logging.getLogger("cw_server.service")


@dataclass(frozen=True)
class Route:
    """Where a reply goes: the peer's routing id, whether it framed with a delimiter (REQ),
    and the ZAP user who sent the request (None without authentication): a reply goes to
    the routing id only while that user is the one sending on it (outbox.py)."""

    identity: bytes
    delimited: bool
    user: str | None = None


def split(frames: list) -> tuple[Route, list, str | None]:
    """(route, payload frames, ZAP user) of a message read with copy=False (zmq.Frame) or as bytes."""
    user = None
    if frames and not isinstance(frames[-1], bytes):
        user = frames[-1].get("User-Id") or None  # set by the authenticator (auth.py) under CURVE
        frames = [frame.bytes for frame in frames]
    identity, rest = frames[0], frames[1:]
    delimited = bool(rest) and rest[0] == b""
    return Route(identity, delimited, user), rest[1:] if delimited else rest, user


def caller_of(route: Route, user: str | None, admins: frozenset[str]) -> Caller:
    """Without authentication the caller is anonymous and their replies are the connection's."""
    return Caller(user=user, admin=user is not None and user in admins,
                  client=user.encode() if user is not None else route.identity)


def read(payload: list) -> object:
    """The one frame of a request as plain msgpack values, its size and shape checked first
    (InvalidArgument otherwise). `request_id_of` then reads its id, so that an error about
    the envelope or a bad array inside it (`checked`) still names its request."""
    if len(payload) != 1:
        raise InvalidArgument(f"a request is exactly one frame after the delimiter; got {len(payload)}")
    scan_frame(payload[0])
    message = unpack_frame(payload[0])
    return message


def receive(frames: list, admins: frozenset[str]) -> tuple[Route, Caller, dict | bytes]:
    """(route, caller, the checked request) of a ROUTER message, or with the error reply
    frame in place of the request when it cannot be one; never raises for what a client sent."""
    route, payload, user = split(frames)
    caller = caller_of(route, user, admins)
    request_id = None
    try:
        message = read(payload)
        request_id = request_id_of(message)
        return route, caller, checked(message)
    except ProtocolError as error:
        return route, caller, pack(reply_error(request_id, error.to_wire()))
    except Exception as error:  # whatever a frame does, the loop survives it
        log.exception("undecodable request")
        problem = InvalidArgument(f"undecodable request: {type(error).__name__}")
        return route, caller, pack(reply_error(request_id, problem.to_wire()))


def request_id_of(message: object) -> str | int | None:
    """The request's id when it has a valid one, so that even an error about the rest of
    the envelope names its request."""
    if isinstance(message, dict):
        found = message.get("id")
        if isinstance(found, (str, int)) and not isinstance(found, bool):
            return found
    return None


def checked(message: object) -> dict:
    """The envelope checked and the body's arrays decoded (typed ProtocolErrors otherwise)."""
    request = check_request(message)
    request["body"] = decode_values(request["body"])
    return request
