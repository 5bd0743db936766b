"""The checkpoint format's names and limits, and the names and bytes that mark pickles.

Every other module of the package reads these; they are written once here so that the
reader, the writer and the digest agree on what a checkpoint holds.
"""
from __future__ import annotations

import re

# The member names and their canonical order are the client's, which writes the archive too.
from cw_client.shared.checkpoint_archive import CONFIG_NAME as CONFIG_NAME
from cw_client.shared.checkpoint_archive import MEMBERS as MEMBERS
from cw_client.shared.checkpoint_archive import WEIGHTS_NAME as WEIGHTS_NAME

FORMAT = "contactworld-checkpoint"
FORMAT_VERSION = 1

DEFAULT_MAX_BYTES = 256 * 2**20  # archive, weights file and the model's tensors
DEFAULT_MAX_CONFIG_BYTES = 64 * 2**10
DEFAULT_MAX_HEADER_BYTES = 2**20  # safetensors JSON header

MANIFEST_KEYS = {"format", "format_version", "model", "task", "provenance"}
OPTIONAL_MANIFEST_KEYS = {"metrics"}
TASK_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")
MAX_CONFIG_INT = 2**16
MAX_CONFIG_TUPLE = 16
MAX_METADATA_ENTRIES = 64
MAX_DIRECTORY_ENTRIES = 64
MAX_ARCHIVE_MEMBERS = 16

# Names of files that hold pickles or code: refused wherever they appear, before reading.
UNSAFE_SUFFIXES = (".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".pt2", ".bin", ".joblib", ".dill",
                   ".torchscript", ".jit", ".mar", ".h5", ".keras")
# Members that mark PyTorch zip checkpoints, TorchScript and torch.export (.pt2) archives.
TORCH_MARKERS = ("data.pkl", "constants.pkl", "code", "archive_format", "byteorder", ".data", "serialized_model.json",
                 "version")

ZIP_MAGIC = b"PK\x03\x04"
NUMPY_MAGIC = b"\x93NUMPY"
COMPRESSED_MAGIC = {b"\x1f\x8b": "gzip", b"BZh": "bzip2", b"\xfd7zXZ\x00": "xz", b"\x28\xb5\x2f\xfd": "zstd",
                    b"7z\xbc\xaf\x27\x1c": "7z", b"Rar!": "rar"}
PICKLE_OPCODES_0 = b"(]}cI" + b"SVLFN"  # first opcodes of protocol 0/1 pickles (heuristic)
