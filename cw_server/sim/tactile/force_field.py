"""TacSL's penalty-based tactile force field on a grid of taxels.

Per taxel (Akinola et al., TacSL, 2024): with d the taxel's penetration into the object, n
the object's surface normal and v_t the tangential velocity of the taxel relative to the
object,
    f_n = k_n * d,    f_t = -min(k_t * |v_t|, mu * f_n) * v_t / |v_t|,
reported in the sensor frame as [normal, shear_x, shear_y]. TacSL's constants k_n = 1,
k_t = 0.1, mu = 2 are used with d in millimetres and v_t in mm/s, so forces are newtons
of the order the gripper actually applies. The shear is the friction the object exerts on
the gel: it points against the gel's sliding relative to the object.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KN = 1.0  # N per mm of penetration
KT = 0.1  # N per mm/s of tangential slip
MU = 2.0


@dataclass(frozen=True)
class TaxelKinematics:
    """What the penalty model needs per taxel, all in the world frame."""

    penetration: np.ndarray  # (R, C) metres, >= 0
    normal: np.ndarray  # (R, C, 3) object surface normal
    relative_velocity: np.ndarray  # (R, C, 3) taxel velocity minus object velocity, m/s


def penalty_force_field(kinematics: TaxelKinematics, sensor_rotation: np.ndarray) -> np.ndarray:
    """(R, C, 3) float32 [normal, shear_x, shear_y] in newtons, shear along the sensor x/y axes."""
    depth_mm = kinematics.penetration * 1e3
    f_normal = KN * depth_mm
    velocity = kinematics.relative_velocity * 1e3
    n = kinematics.normal
    tangential = velocity - np.sum(velocity * n, axis=-1, keepdims=True) * n
    speed = np.linalg.norm(tangential, axis=-1)
    magnitude = np.minimum(KT * speed, MU * f_normal)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(speed[..., None] > 1e-9, tangential / speed[..., None], 0.0)
    shear = -magnitude[..., None] * direction
    shear_x = shear @ sensor_rotation[:, 0]
    shear_y = shear @ sensor_rotation[:, 1]
    touching = depth_mm > 0.0
    field = np.stack([f_normal, shear_x * touching, shear_y * touching], axis=-1)
    return field.astype(np.float32)
