"""The safetensors header, parsed here before the data is read or any tensor allocated.

A little-endian u64 length (at most max_header_bytes), then a JSON object of tensor entries
{dtype, shape, data_offsets} (only `__metadata__`, a flat str->str map, besides), whose
offsets tile the data section exactly and whose byte counts match shape x dtype. A weights
file that is really a pickle, zip or numpy file is refused by its first bytes.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import torch

from cw_server.model.checkpoint.archive import Blob
from cw_server.model.checkpoint.errors import CheckpointTooLarge, MalformedCheckpoint, UnsafeCheckpoint
from cw_server.model.checkpoint.format import (
    DEFAULT_MAX_HEADER_BYTES,
    MAX_METADATA_ENTRIES,
    NUMPY_MAGIC,
    WEIGHTS_NAME,
    ZIP_MAGIC,
)
from cw_server.model.checkpoint.manifest import strict_json
from cw_server.model.checkpoint.sniff import is_pickle, looks_like_old_pickle, sniff_numpy

SAFETENSORS_DTYPES: dict[str, torch.dtype] = {
    "F64": torch.float64, "F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16,
    "I64": torch.int64, "I32": torch.int32, "I16": torch.int16, "I8": torch.int8, "U8": torch.uint8,
    "BOOL": torch.bool,
}
DTYPE_NAMES = {dtype: name for name, dtype in SAFETENSORS_DTYPES.items()}

@dataclass(frozen=True)
class TensorEntry:
    """One tensor of the header: its dtype, shape and byte span [begin, end) in the data section."""

    dtype: torch.dtype
    shape: tuple[int, ...]
    begin: int
    end: int


def _sniff_weights(prefix: bytes, size: int, what: str) -> None:
    """Refuse a weights file that is a pickle, zip or numpy file before reading it as safetensors."""
    if prefix.startswith(ZIP_MAGIC):
        raise UnsafeCheckpoint(f"{what} is a zip archive (PyTorch and TorchScript checkpoints are zips of pickles), "
                               "not safetensors")
    if prefix.startswith(NUMPY_MAGIC):
        raise sniff_numpy(prefix, what)
    length = struct.unpack("<Q", prefix[:8])[0] if len(prefix) >= 8 else None
    plausible = length is not None and prefix[8:9] == b"{" and length <= size - 8
    if is_pickle(prefix) and not plausible:
        raise UnsafeCheckpoint(f"{what} is a pickle (protocol {prefix[1]}), not safetensors; pickles run code")
    if prefix[8:9] != b"{":
        if looks_like_old_pickle(prefix) or prefix[:1] in (b"c", b"(") and b"\n" in prefix[:64]:
            raise UnsafeCheckpoint(f"{what} looks like a protocol-0/1 pickle, not safetensors")
        raise MalformedCheckpoint(f"{what} is not a safetensors file")


def parse_safetensors_header(blob: Blob, max_header_bytes: int = DEFAULT_MAX_HEADER_BYTES
                             ) -> tuple[dict[str, TensorEntry], dict, int]:
    """Validate the header of safetensors BLOB; returns (entries, __metadata__, header length).

    Reads only the first 8 + header bytes. Entries are {dtype, shape, data_offsets}; the
    offsets must tile the data section [0, size - 8 - n) exactly, in any order.
    """
    what = WEIGHTS_NAME
    if blob.size < 10:
        raise MalformedCheckpoint(f"{what} is {blob.size} bytes: too short for safetensors")
    prefix = blob.read(0, 4096)
    _sniff_weights(prefix, blob.size, what)
    length = struct.unpack("<Q", prefix[:8])[0]
    if length > max_header_bytes:
        raise CheckpointTooLarge(f"{what} declares a {length}-byte header, above the limit of {max_header_bytes}")
    if length > blob.size - 8:
        raise MalformedCheckpoint(f"{what} declares a {length}-byte header but holds only {blob.size - 8} bytes "
                                  "after the length")
    raw = blob.read(8, length)
    if len(raw) != length:
        raise MalformedCheckpoint(f"{what} is truncated inside its header")
    header = strict_json(raw.rstrip(b" "), f"{what} header")  # the writer pads with spaces
    if not isinstance(header, dict):
        raise MalformedCheckpoint(f"{what} header must be a JSON object")
    metadata = header.pop("__metadata__", {})
    if metadata is None:
        metadata = {}
    if (not isinstance(metadata, dict) or len(metadata) > MAX_METADATA_ENTRIES
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in metadata.items())):
        raise MalformedCheckpoint(f"{what} header: __metadata__ must be a flat map of strings "
                                  f"(at most {MAX_METADATA_ENTRIES})")
    entries: dict[str, TensorEntry] = {}
    for name, entry in header.items():
        if name.startswith("__"):
            raise MalformedCheckpoint(f"{what} header: unknown special key {name!r:.80}")
        if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data_offsets"}:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} must hold exactly dtype, shape, "
                                      "data_offsets")
        dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
        if not isinstance(dtype, str) or dtype not in SAFETENSORS_DTYPES:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} has unsupported dtype {dtype!r:.40}; "
                                      f"known {sorted(SAFETENSORS_DTYPES)}")
        if (not isinstance(shape, list) or len(shape) > 8
                or not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < 2**48 for d in shape)):
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} has a bad shape {shape!r:.80}")
        if (not isinstance(offsets, list) or len(offsets) != 2
                or not all(isinstance(o, int) and not isinstance(o, bool) and o >= 0 for o in offsets)):
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} has bad data_offsets {offsets!r:.80}")
        torch_dtype = SAFETENSORS_DTYPES[dtype]
        nbytes = math.prod(shape) * torch_dtype.itemsize
        if offsets[1] - offsets[0] != nbytes:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} spans {offsets[1] - offsets[0]} bytes; "
                                      f"shape {shape} x {dtype} needs {nbytes}")
        entries[name] = TensorEntry(torch_dtype, tuple(shape), offsets[0], offsets[1])
    data_size = blob.size - 8 - length
    position = 0
    for name, entry in sorted(entries.items(), key=lambda item: (item[1].begin, item[1].end)):
        if entry.begin != position:
            raise MalformedCheckpoint(f"{what} header: tensor {name!r:.80} starts at {entry.begin}, expected "
                                      f"{position} (tensors must tile the data without gaps or overlaps)")
        position = entry.end
    if position != data_size:
        raise MalformedCheckpoint(f"{what}: tensors cover {position} bytes of a {data_size}-byte data section")
    return entries, metadata, length
