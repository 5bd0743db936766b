"""config.json: strict JSON, a known format and architecture, typed and bounded fields.

The model's fields are bounded before the model is built, so a config cannot ask the
server to allocate an enormous network; only then does ModelConfig judge their values.
"""
from __future__ import annotations

import json
from dataclasses import fields
from typing import Any

from cw_server.model.checkpoint.errors import MalformedCheckpoint, UnsupportedCheckpoint, check_limit
from cw_server.model.checkpoint.format import (
    CONFIG_NAME,
    DEFAULT_MAX_CONFIG_BYTES,
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_KEYS,
    MAX_CONFIG_INT,
    MAX_CONFIG_TUPLE,
    OPTIONAL_MANIFEST_KEYS,
    TASK_PATTERN,
)
from cw_server.model.config import ARCHITECTURE, CONFIG_VERSION, ConfigError, ModelConfig


def strict_json(data: bytes, what: str) -> Any:
    """DATA as JSON, refusing invalid UTF-8, duplicate keys, NaN and Infinity."""
    def pairs(items):
        result = {}
        for key, value in items:
            if key in result:
                raise MalformedCheckpoint(f"{what}: duplicate key {key!r}")
            result[key] = value
        return result

    def constant(name):
        raise MalformedCheckpoint(f"{what}: {name} is not JSON")

    try:
        text = data.decode("utf-8")
        return json.loads(text, object_pairs_hook=pairs, parse_constant=constant)
    except MalformedCheckpoint:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise MalformedCheckpoint(f"{what} is not valid UTF-8 JSON: {str(error)[:200]}") from None


# ModelConfig's field annotations (strings: `from __future__ import annotations`) -> a scalar
# type, or (tuple, item type) for a tuple field, which JSON writes as a list.
_FIELD_KINDS: dict[str, type | tuple[type, type]] = {
    "str": str, "int": int, "bool": bool, "tuple[str, ...]": (tuple, str), "tuple[int, ...]": (tuple, int)}


def _check_model_fields(model: dict) -> None:
    """Types and sizes of the model config's fields (bounds the model before it is built)."""
    kinds = {f.name: str(f.type) for f in fields(ModelConfig)}
    for name, value in model.items():
        kind = _FIELD_KINDS.get(kinds.get(name, ""))
        if kind is None:
            continue  # unknown fields: ModelConfig.from_dict names them
        if isinstance(kind, tuple):
            item = kind[1]
            ok = (isinstance(value, list) and 1 <= len(value) <= MAX_CONFIG_TUPLE
                  and all(isinstance(v, item) and not isinstance(v, bool) for v in value))
            if ok and item is int:
                ok = all(1 <= v <= MAX_CONFIG_INT for v in value)
            if not ok:
                raise MalformedCheckpoint(f"config.json: model.{name} must be a list of 1 to {MAX_CONFIG_TUPLE} "
                                          f"{'positive integers' if item is int else 'strings'}; got {value!r:.100}")
        elif kind is int:
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_CONFIG_INT:
                raise MalformedCheckpoint(f"config.json: model.{name} must be an integer in [1, {MAX_CONFIG_INT}]; "
                                          f"got {value!r:.100}")
        elif not isinstance(value, kind):
            raise MalformedCheckpoint(f"config.json: model.{name} must be a {kind.__name__}; got {value!r:.100}")


def parse_manifest(data: bytes, max_config_bytes: int = DEFAULT_MAX_CONFIG_BYTES) -> tuple[ModelConfig, dict]:
    """config.json's bytes -> (ModelConfig, the manifest dict), strictly validated."""
    check_limit(len(data), max_config_bytes, CONFIG_NAME)
    manifest = strict_json(data, CONFIG_NAME)
    if not isinstance(manifest, dict):
        raise MalformedCheckpoint("config.json must hold a JSON object")
    if manifest.get("format") != FORMAT:
        raise UnsupportedCheckpoint(f"config.json: format {manifest.get('format')!r:.80} is not {FORMAT!r}")
    version = manifest.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        newer = isinstance(version, int) and not isinstance(version, bool) and version > FORMAT_VERSION
        raise UnsupportedCheckpoint(f"config.json: format_version {version!r:.40} "
                                    f"{'is newer than' if newer else 'is not'} the version this server reads "
                                    f"({FORMAT_VERSION})")
    keys = set(manifest)
    unknown, missing = sorted(keys - MANIFEST_KEYS - OPTIONAL_MANIFEST_KEYS), sorted(MANIFEST_KEYS - keys)
    if unknown or missing:
        raise MalformedCheckpoint(f"config.json: keys must be {sorted(MANIFEST_KEYS)} (+ optional "
                                  f"{sorted(OPTIONAL_MANIFEST_KEYS)}); unknown {unknown}, missing {missing}")
    model = manifest["model"]
    if not isinstance(model, dict):
        raise MalformedCheckpoint("config.json: model must be an object")
    if model.get("architecture") != ARCHITECTURE:
        raise UnsupportedCheckpoint(f"config.json: architecture {model.get('architecture')!r:.80} is unknown; "
                                    f"this server builds {ARCHITECTURE!r}")
    cversion = model.get("config_version")
    if not isinstance(cversion, int) or isinstance(cversion, bool) or cversion != CONFIG_VERSION:
        raise UnsupportedCheckpoint(f"config.json: model config_version {cversion!r:.40} is not the version "
                                    f"this server reads ({CONFIG_VERSION})")
    _check_model_fields(model)
    try:
        config = ModelConfig.from_dict(model)
    except ConfigError as error:
        raise MalformedCheckpoint(f"config.json: {error}") from None
    task = manifest["task"]
    if task is not None and (not isinstance(task, str) or not TASK_PATTERN.match(task)):
        raise MalformedCheckpoint(f"config.json: task must be null or a task id; got {task!r:.80}")
    if not isinstance(manifest["provenance"], dict):
        raise MalformedCheckpoint("config.json: provenance must be an object")
    if manifest.get("metrics") is not None and not isinstance(manifest["metrics"], dict):
        raise MalformedCheckpoint("config.json: metrics must be an object or null")
    return config, manifest
