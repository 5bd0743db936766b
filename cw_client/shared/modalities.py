"""The six ContactWorld observation kinds, their keys, shapes, dtypes and bounds, and the
action's: named once.

Both the server (which renders them) and thin clients (which request and decode them)
import this module, so a key is never spelled twice and never parsed: code that needs to
know what a key holds asks its `ModalitySpec` (kind, finger, bounds). Shapes follow the
paper's public code (table "modality_spec"); tactile keys exist once per finger. The
action's bounds (`ACTION_SPEC`) are what the controller clips to, what the Gymnasium
environment's action space says and what `task_spec` sends.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WRIST = "wrist"
FRONT = "front"
POINTCLOUD = "pointcloud"

RIGHT = "right"  # the paper's tactile finger
LEFT = "left"
FINGERS = (RIGHT, LEFT)

# What an array holds: an RGB image (a camera or a gel camera), a depth image (the gel's
# penetration), a coloured point cloud, or a force field (normal + shear per taxel).
RGB = "rgb"
DEPTH = "depth"
POINTS = "pointcloud"
FORCE_FIELD = "force_field"
TACTILE_KINDS = (DEPTH, RGB, FORCE_FIELD)

TACTILE_IMAGE_SHAPE = (320, 240)  # rows x cols of the gel camera
FORCE_FIELD_SHAPE = (10, 14)  # rows x cols of taxels
POINTCLOUD_SIZE = 1024


def tactile_key(kind: str, finger: str) -> str:
    """The observation key of tactile KIND (depth, rgb, force_field) on FINGER."""
    if kind not in TACTILE_KINDS or finger not in FINGERS:
        raise ValueError(f"no tactile key for kind {kind!r} on finger {finger!r}; kinds {TACTILE_KINDS}, "
                         f"fingers {FINGERS}")
    return f"tactile_{kind}_{finger}"


def tactile_depth_key(finger: str) -> str:
    return tactile_key(DEPTH, finger)


def tactile_rgb_key(finger: str) -> str:
    return tactile_key(RGB, finger)


def tactile_force_field_key(finger: str) -> str:
    return tactile_key(FORCE_FIELD, finger)


@dataclass(frozen=True)
class ModalitySpec:
    """One observation array: its key, what it holds (kind, finger), shape, dtype and bounds.

    `low`/`high` are the values the array can take: 0..255 for uint8 images, None for
    metres and newtons (unbounded by construction)."""

    key: str
    kind: str  # RGB, DEPTH, POINTS or FORCE_FIELD
    shape: tuple[int, ...]
    dtype: np.dtype
    finger: str | None = None  # the finger of a tactile key; None for cameras and the point cloud

    @property
    def tactile(self) -> bool:
        return self.finger is not None

    @property
    def low(self) -> int | None:
        return 0 if self.dtype == np.uint8 else None

    @property
    def high(self) -> int | None:
        return 255 if self.dtype == np.uint8 else None

    def empty(self) -> np.ndarray:
        return np.zeros(self.shape, dtype=self.dtype)

    def describe(self) -> dict:
        """The wire form of `task_spec` (docs/protocol.md): {shape, dtype, low, high}."""
        return {"shape": list(self.shape), "dtype": self.dtype.str, "low": self.low, "high": self.high}


def _specs() -> dict[str, ModalitySpec]:
    uint8, float32 = np.dtype(np.uint8), np.dtype(np.float32)
    specs = [
        ModalitySpec(WRIST, RGB, (256, 256, 3), uint8),
        ModalitySpec(FRONT, RGB, (256, 256, 3), uint8),
        ModalitySpec(POINTCLOUD, POINTS, (POINTCLOUD_SIZE, 6), float32),
    ]
    for finger in FINGERS:
        specs += [
            ModalitySpec(tactile_key(DEPTH, finger), DEPTH, TACTILE_IMAGE_SHAPE, float32, finger),
            ModalitySpec(tactile_key(RGB, finger), RGB, TACTILE_IMAGE_SHAPE + (3,), uint8, finger),
            ModalitySpec(tactile_key(FORCE_FIELD, finger), FORCE_FIELD, FORCE_FIELD_SHAPE + (3,), float32, finger),
        ]
    return {spec.key: spec for spec in specs}


MODALITY_SPECS: dict[str, ModalitySpec] = _specs()
ALL_MODALITIES: tuple[str, ...] = tuple(MODALITY_SPECS)
# What a session observes when it names no modalities (`open`), and what the Gymnasium ids
# make by default: the paper's point cloud and right-finger force field.
DEFAULT_MODALITIES: tuple[str, ...] = (POINTCLOUD, tactile_force_field_key(RIGHT))


@dataclass(frozen=True)
class ActionSpec:
    """An action: `dim` float32 entries (the task's: 6 for a pose delta, 7 with the
    gripper), each in [low, high]. The controller clips to these bounds, so a policy's
    action space and the simulator's cannot disagree."""

    low: float = -1.0
    high: float = 1.0
    dtype: np.dtype = np.dtype(np.float32)

    def clip(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action, self.low, self.high)

    def describe(self, dim: int) -> dict:
        """The wire form of `task_spec`'s action (docs/protocol.md): {shape, dtype, low, high}."""
        return {"shape": [dim], "dtype": self.dtype.str, "low": self.low, "high": self.high}


ACTION_SPEC = ActionSpec()


def validate_modalities(modalities: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Return the modalities as a tuple, or raise ValueError naming the unknown keys."""
    unknown = [m for m in modalities if m not in MODALITY_SPECS]
    if unknown:
        raise ValueError(f"unknown modalities {unknown}; known: {list(ALL_MODALITIES)}")
    if len(set(modalities)) != len(modalities):
        raise ValueError(f"duplicate modalities in {list(modalities)}")
    return tuple(modalities)
