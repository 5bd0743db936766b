"""The six ContactWorld observation keys, their shapes and dtypes: named once.

Both the server (which renders them) and thin clients (which request and decode them)
import this module, so a key is never spelled twice. Shapes follow the paper's public
code (table "modality_spec"); tactile keys exist once per finger.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WRIST = "wrist"
FRONT = "front"
POINTCLOUD = "pointcloud"

FINGERS = ("right", "left")


def tactile_depth_key(finger: str) -> str:
    return f"tactile_depth_{finger}"


def tactile_rgb_key(finger: str) -> str:
    return f"tactile_rgb_{finger}"


def tactile_force_field_key(finger: str) -> str:
    return f"tactile_force_field_{finger}"


TACTILE_IMAGE_SHAPE = (320, 240)  # rows x cols of the gel camera
FORCE_FIELD_SHAPE = (10, 14)  # rows x cols of taxels
POINTCLOUD_SIZE = 1024


@dataclass(frozen=True)
class ModalitySpec:
    """Shape and dtype of one observation array."""

    key: str
    shape: tuple[int, ...]
    dtype: np.dtype

    def empty(self) -> np.ndarray:
        return np.zeros(self.shape, dtype=self.dtype)


def _specs() -> dict[str, ModalitySpec]:
    specs = [
        ModalitySpec(WRIST, (256, 256, 3), np.dtype(np.uint8)),
        ModalitySpec(FRONT, (256, 256, 3), np.dtype(np.uint8)),
        ModalitySpec(POINTCLOUD, (POINTCLOUD_SIZE, 6), np.dtype(np.float32)),
    ]
    for finger in FINGERS:
        specs += [
            ModalitySpec(tactile_depth_key(finger), TACTILE_IMAGE_SHAPE, np.dtype(np.float32)),
            ModalitySpec(tactile_rgb_key(finger), TACTILE_IMAGE_SHAPE + (3,), np.dtype(np.uint8)),
            ModalitySpec(tactile_force_field_key(finger), FORCE_FIELD_SHAPE + (3,), np.dtype(np.float32)),
        ]
    return {spec.key: spec for spec in specs}


MODALITY_SPECS: dict[str, ModalitySpec] = _specs()
ALL_MODALITIES: tuple[str, ...] = tuple(MODALITY_SPECS)


def validate_modalities(modalities: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Return the modalities as a tuple, or raise ValueError naming the unknown keys."""
    unknown = [m for m in modalities if m not in MODALITY_SPECS]
    if unknown:
        raise ValueError(f"unknown modalities {unknown}; known: {list(ALL_MODALITIES)}")
    if len(set(modalities)) != len(modalities):
        raise ValueError(f"duplicate modalities in {list(modalities)}")
    return tuple(modalities)
