"""Protocol v1 wire codec: the one definition of the format (docs/protocol.md).

Every message is one ZeroMQ frame holding one msgpack map. Arrays travel as plain maps
{dtype, shape, data} with an allow-listed little-endian dtype code and raw bytes whose
length must match the shape; msgpack extension types are refused and nothing is pickled,
so a peer in any language can produce and check every message. The server imports this
module, so client and server can never disagree on the format.
"""
from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from cw_client.shared.errors import FailedPrecondition, InvalidArgument

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 0
PROTOCOL_VERSION = f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}"
DEFAULT_ADDRESS = "tcp://127.0.0.1:5555"
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # the server's ZMQ_MAXMSGSIZE; docs/protocol.md "Limits"
MAX_ARRAY_DIMS = 8
MAX_NESTING = 64  # maps and lists inside each other; deeper values are refused, not recursed into
MAX_ID_CHARS = 128  # request ids, session tokens, upload and job ids: what the server writes stays small
MAX_REQUEST_ELEMENTS = 4096  # msgpack values in one request frame (scan_frame); bodies are small maps

# dtype code -> numpy dtype. Codes are numpy's array-interface strings: byte order first
# ('<' little endian, '|' not applicable), then kind and size in bytes.
DTYPES: dict[str, np.dtype] = {code: np.dtype(code) for code in (
    "|b1", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8")}
ARRAY_KEYS = frozenset(("dtype", "shape", "data"))
REQUEST_KEYS = frozenset(("v", "id", "op", "session", "body"))


def dtype_code(dtype: np.dtype) -> str:
    """The wire code of a numpy dtype (big-endian inputs are converted by the encoder)."""
    dtype = np.dtype(dtype).newbyteorder("<") if np.dtype(dtype).byteorder == ">" else np.dtype(dtype)
    code = dtype.str
    if code not in DTYPES:
        raise InvalidArgument(f"dtype {dtype} cannot travel; allowed: {sorted(DTYPES)}")
    return code


def encode_array(array: np.ndarray) -> dict:
    """The wire map {dtype, shape, data} of ARRAY (C order, little endian, data as bin);
    InvalidArgument for a dtype that cannot travel."""
    array = np.asarray(array)
    code = dtype_code(array.dtype)
    contiguous = np.ascontiguousarray(array, dtype=DTYPES[code])
    # a memoryview packs as bin without the extra copy .tobytes() would make
    data = contiguous.data.cast("B") if contiguous.size else b""
    return {"dtype": code, "shape": list(array.shape), "data": data}


def decode_array(value: dict) -> np.ndarray:
    """A checked, writable ndarray from a {dtype, shape, data} map; InvalidArgument otherwise."""
    code, shape, data = value["dtype"], value["shape"], value["data"]
    if not isinstance(code, str) or code not in DTYPES:
        raise InvalidArgument(f"array dtype {code!r} is not allowed; allowed: {sorted(DTYPES)}")
    if (not isinstance(shape, (list, tuple)) or len(shape) > MAX_ARRAY_DIMS
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
        raise InvalidArgument(f"array shape must be a list of at most {MAX_ARRAY_DIMS} non-negative ints; "
                              f"got {shape!r}")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InvalidArgument("array data must be msgpack bin (raw bytes)")
    dtype = DTYPES[code]
    expected = math.prod(shape) * dtype.itemsize  # exact ints: numpy's prod took 3 us of a 5 us decode
    if len(data) != expected:
        raise InvalidArgument(f"array data holds {len(data)} bytes; shape {list(shape)} of {code} needs {expected}")
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def _to_wire(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return encode_array(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {str(k): _to_wire(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_wire(v) for v in obj]
    return obj


def _from_wire(obj: Any, depth: int = 0) -> Any:
    if depth > MAX_NESTING:
        raise InvalidArgument(f"values nested deeper than {MAX_NESTING} levels are refused")
    if isinstance(obj, dict):
        if obj.keys() == ARRAY_KEYS:
            return decode_array(obj)
        return {k: _from_wire(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_wire(v, depth + 1) for v in obj]
    if isinstance(obj, msgpack.Timestamp):  # ext type -1: decoded without ext_hook, still an extension
        raise InvalidArgument("msgpack extension types are not part of the protocol (got a timestamp)")
    return obj


def _refuse_extension(code: int, data: bytes) -> Any:
    raise InvalidArgument(f"msgpack extension types are not part of the protocol (got type {code})")


def pack(obj: Any) -> bytes:
    """Python object (numpy arrays anywhere inside) -> one msgpack frame."""
    return msgpack.packb(_to_wire(obj), use_bin_type=True)


class FramePacker:
    """Packs frames exactly as `pack` does, into one buffer kept from frame to frame.

    `view(obj)` is a memoryview of the frame, valid until the next `view`: no buffer is
    allocated and grown for each frame, and the frame is not copied into a bytes object, for
    a process that writes every frame somewhere else at once (a session worker's replies,
    cw_server/service/worker_pipe.py). The buffer keeps the size of the largest frame."""

    def __init__(self) -> None:
        self._packer = msgpack.Packer(use_bin_type=True, autoreset=False)
        self._view: memoryview | None = None

    def view(self, obj: Any) -> memoryview:
        if self._view is not None:
            self._view.release()  # the packer refuses to change a buffer that is still exported
            self._view = None
        self._packer.reset()
        self._packer.pack(_to_wire(obj))
        self._view = self._packer.getbuffer()
        return self._view


def unpack(frame: bytes | memoryview, *, max_bytes: int = MAX_MESSAGE_BYTES) -> Any:
    """One msgpack frame -> Python object with arrays decoded; InvalidArgument for anything
    that is not exactly one well-formed msgpack value within the limits."""
    return decode_values(unpack_frame(frame, max_bytes=max_bytes))


def decode_values(obj: Any) -> Any:
    """Arrays ({dtype, shape, data} maps) decoded and checked, nesting and extension types
    refused. Separate from `unpack_frame` so that a server can read a request's id before a
    bad array inside it is reported (the error then names the request)."""
    return _from_wire(obj)


def unpack_frame(frame: bytes | memoryview, *, max_bytes: int = MAX_MESSAGE_BYTES) -> Any:
    """One msgpack frame -> plain msgpack values (arrays still maps)."""
    if len(frame) > max_bytes:
        raise InvalidArgument(f"message of {len(frame)} bytes exceeds the {max_bytes}-byte limit")
    try:
        obj = msgpack.unpackb(frame, raw=False, strict_map_key=True, ext_hook=_refuse_extension,
                              use_list=True)
    except InvalidArgument:
        raise
    except (ValueError, TypeError, msgpack.UnpackException, msgpack.ExtraData) as exc:
        reason = str(exc) or "malformed or truncated data"
        raise InvalidArgument(f"not a single msgpack value: {type(exc).__name__}: {reason}") from None
    return obj


# msgpack header byte -> (bytes of a fixed payload | a length field, kind). Kinds: "s" scalar,
# "str", "bin", "array", "map"; a length field is ("len", width). Extension types are absent:
# the protocol has none, so they fail the scan like the reserved byte 0xc1.
_FIXED = {0xc0: 0, 0xc2: 0, 0xc3: 0, 0xca: 4, 0xcb: 8, 0xcc: 1, 0xcd: 2, 0xce: 4, 0xcf: 8,
          0xd0: 1, 0xd1: 2, 0xd2: 4, 0xd3: 8}
_SIZED = {0xc4: (1, "bin"), 0xc5: (2, "bin"), 0xc6: (4, "bin"), 0xd9: (1, "str"), 0xda: (2, "str"),
          0xdb: (4, "str"), 0xdc: (2, "array"), 0xdd: (4, "array"), 0xde: (2, "map"), 0xdf: (4, "map")}
_EXTENSIONS = frozenset((0xc7, 0xc8, 0xc9, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8))


def scan_frame(frame: bytes, *, max_elements: int = MAX_REQUEST_ELEMENTS, max_depth: int = MAX_NESTING) -> None:
    """Walk a frame's msgpack headers without building any value: InvalidArgument unless it
    is one value of at most `max_elements` values and `max_depth` nested containers whose
    map keys are all strings and which holds no extension type.

    Run before decoding, it bounds the decoder's work by the element count instead of the
    frame size (a frame of empty maps or nils costs a C decoder seconds and gigabytes, and
    this walk stops after `max_elements` headers); string and bin payloads are skipped, not
    read, so a 1 MiB upload chunk costs one header."""
    end = len(frame)
    position = elements = 0
    remaining = [1]  # values still to read in each open container, the outermost first
    is_map = [False]
    seen = [0]
    while remaining:
        if remaining[-1] == 0:
            remaining.pop(), is_map.pop(), seen.pop()
            continue
        if position >= end:
            raise InvalidArgument("not a single msgpack value: truncated data")
        key = is_map[-1] and seen[-1] % 2 == 0
        remaining[-1] -= 1
        seen[-1] += 1
        elements += 1
        if elements > max_elements:
            raise InvalidArgument(f"a request holds at most {max_elements} msgpack values")
        byte = frame[position]
        position += 1
        count, kind = 0, "s"
        if byte <= 0x7f or byte >= 0xe0:
            pass
        elif byte <= 0x8f:
            count, kind = byte & 0x0f, "map"
        elif byte <= 0x9f:
            count, kind = byte & 0x0f, "array"
        elif byte <= 0xbf:
            position += byte & 0x1f
            kind = "str"
        elif byte in _FIXED:
            position += _FIXED[byte]
        elif byte in _SIZED:
            width, kind = _SIZED[byte]
            if position + width > end:
                raise InvalidArgument("not a single msgpack value: truncated data")
            count = int.from_bytes(frame[position:position + width], "big")
            position += width
            if kind in ("str", "bin"):
                position += count
        elif byte in _EXTENSIONS:
            raise InvalidArgument("msgpack extension types are not part of the protocol")
        else:
            raise InvalidArgument(f"not a single msgpack value: reserved byte 0x{byte:02x}")
        if key and kind != "str":
            raise InvalidArgument("map keys must be strings")
        if kind in ("map", "array"):
            if len(remaining) > max_depth:
                raise InvalidArgument(f"values nested deeper than {max_depth} levels are refused")
            remaining.append(2 * count if kind == "map" else count)
            is_map.append(kind == "map")
            seen.append(0)
    if position != end:
        raise InvalidArgument("not a single msgpack value: " + ("truncated data" if position > end else "extra data"))


def request(op: str, body: dict | None = None, *, request_id: str, session: str | None = None) -> dict:
    """A request envelope; `request_id` must be unique per client (retries reuse it)."""
    message = {"v": PROTOCOL_MAJOR, "id": request_id, "op": op, "body": body or {}}
    if session is not None:
        message["session"] = session
    return message


def reply_ok(request_id: Any, body: dict | None = None) -> dict:
    """A success reply envelope for REQUEST_ID (the request's own id, of its own type)."""
    return {"v": PROTOCOL_MAJOR, "id": request_id, "ok": True, "body": body or {}}


def reply_error(request_id: Any, error: dict) -> dict:
    """An error reply envelope; ERROR is a `ProtocolError.to_wire()` map {code, message,
    retryable, retry_after_s?}."""
    return {"v": PROTOCOL_MAJOR, "id": request_id, "ok": False, "error": error}


def check_request(message: Any) -> dict:
    """The envelope's fields validated (types, version); typed errors otherwise."""
    if not isinstance(message, dict):
        raise InvalidArgument(f"a request is a msgpack map; got {type(message).__name__}")
    unknown = set(message) - REQUEST_KEYS
    if unknown:
        raise InvalidArgument(f"unknown envelope fields {sorted(unknown)}; allowed: {sorted(REQUEST_KEYS)}")
    for key in ("v", "id", "op"):
        if key not in message:
            raise InvalidArgument(f"request lacks {key!r}")
    v = message["v"]
    if not isinstance(v, int) or isinstance(v, bool):
        raise InvalidArgument(f"'v' must be the integer protocol major version; got {v!r}")
    if v != PROTOCOL_MAJOR:
        raise FailedPrecondition(f"protocol major version {v} is not supported; this server speaks {PROTOCOL_VERSION}")
    if not isinstance(message["id"], (str, int)) or isinstance(message["id"], bool):
        raise InvalidArgument("'id' must be a string or an integer")
    if isinstance(message["id"], str) and not 0 < len(message["id"]) <= MAX_ID_CHARS:
        raise InvalidArgument(f"'id' strings must have 1 to {MAX_ID_CHARS} characters")
    if not isinstance(message["op"], str):
        raise InvalidArgument("'op' must be a string")
    if "session" in message and not (isinstance(message["session"], str)
                                     and 0 < len(message["session"]) <= MAX_ID_CHARS):
        raise InvalidArgument(f"'session' must be a string of 1 to {MAX_ID_CHARS} characters")
    body = message.get("body", {})
    if not isinstance(body, dict):
        raise InvalidArgument(f"'body' must be a map; got {type(body).__name__}")
    if body.keys() == ARRAY_KEYS:  # checked before anything decodes it: it would decode to an array
        raise InvalidArgument("'body' must be a map of the op's fields; got an array map {dtype, shape, data}")
    return {"v": v, "id": message["id"], "op": message["op"], "session": message.get("session"), "body": body}
