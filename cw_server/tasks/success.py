"""The paper's success criterion and the pose errors behind it.

An episode succeeds only when both the manipulated object and the end effector are within
1 cm and 15 degrees of the goal, orientation error being 2 * acos(|q1 . q2|).

A pair is *hard* when it starts far from solved: an initial error above twice its
tolerance (object or end-effector position above 2 cm, or orientation above 30 degrees).
Many held-out pairs start within a step or two of success; the success rate on the hard
ones shows a planner's skill where it is needed. This is the one definition of it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

POSITION_TOLERANCE = 0.01  # m
ORIENTATION_TOLERANCE_DEG = 15.0
HARD_FACTOR = 2.0  # a hard pair starts with an error above HARD_FACTOR x its tolerance


@dataclass(frozen=True)
class PoseErrors:
    object_position: float  # m
    object_orientation_deg: float
    ee_position: float  # m
    ee_orientation_deg: float

    @property
    def success(self) -> bool:
        return (self.object_position < POSITION_TOLERANCE and self.ee_position < POSITION_TOLERANCE
                and self.object_orientation_deg < ORIENTATION_TOLERANCE_DEG
                and self.ee_orientation_deg < ORIENTATION_TOLERANCE_DEG)

    @property
    def hard(self) -> bool:
        """Whether a pair starting with these errors is hard (module docstring)."""
        position_limit = HARD_FACTOR * POSITION_TOLERANCE
        orientation_limit = HARD_FACTOR * ORIENTATION_TOLERANCE_DEG
        return (self.object_position > position_limit or self.ee_position > position_limit
                or self.object_orientation_deg > orientation_limit or self.ee_orientation_deg > orientation_limit)

    def as_dict(self) -> dict[str, float]:
        return {"object_position_m": self.object_position, "object_orientation_deg": self.object_orientation_deg,
                "ee_position_m": self.ee_position, "ee_orientation_deg": self.ee_orientation_deg}

    @classmethod
    def from_dict(cls, values: dict[str, float]) -> PoseErrors:
        """Inverse of `as_dict` (episode records carry errors in that form)."""
        return cls(object_position=float(values["object_position_m"]),
                   object_orientation_deg=float(values["object_orientation_deg"]),
                   ee_position=float(values["ee_position_m"]), ee_orientation_deg=float(values["ee_orientation_deg"]))


def orientation_error_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    """Angle between two unit quaternions (any order convention, sign-invariant)."""
    dot = abs(float(np.dot(q1, q2)) / (np.linalg.norm(q1) * np.linalg.norm(q2)))
    return float(np.degrees(2.0 * np.arccos(min(1.0, dot))))


def _poses(source: Any) -> tuple[np.ndarray, np.ndarray]:
    """Object and end-effector 7-D poses from an env `info` dict or a `SimState`."""
    if isinstance(source, dict):
        return np.asarray(source["object_pose"], float), np.asarray(source["ee_pose"], float)
    return np.asarray(source.object_pose, float), np.asarray(source.ee_pose, float)


def pose_errors(current: Any, goal: Any) -> PoseErrors:
    obj, ee = _poses(current)
    goal_obj, goal_ee = _poses(goal)
    return PoseErrors(
        object_position=float(np.linalg.norm(obj[:3] - goal_obj[:3])),
        object_orientation_deg=orientation_error_deg(obj[3:], goal_obj[3:]),
        ee_position=float(np.linalg.norm(ee[:3] - goal_ee[:3])),
        ee_orientation_deg=orientation_error_deg(ee[3:], goal_ee[3:]),
    )


def success(state_or_info: Any, goal: Any) -> bool:
    """True when object and end effector both match the goal within 1 cm and 15 degrees.

    Either argument may be an env `info` dict (keys `object_pose`, `ee_pose`) or a `SimState`.
    """
    return pose_errors(state_or_info, goal).success
