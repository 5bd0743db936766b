"""TacSL's tactile force field on a grid of taxels, calibrated to the solver's pad force.

TacSL (Akinola et al., 2024) gives each taxel, with d its penetration into the object, n the
object's surface normal and v_t the tangential velocity of the taxel relative to the object,
    f_n = k_n * d,    f_t = -min(k_t * |v_t|, mu * f_n) * v_t / |v_t|,
reported in the sensor frame as [normal, shear_x, shear_y] in newtons.

Normal channel. A fixed k_n makes the pad total scale with the contact area: with the
TACTO-style push depth on every covered taxel, the sum over a pad measured 2.2-2.9x the
normal force PyBullet's solver applied to it. Here the solver's pad force F (N, summed over
its contact points on the gel link) is the total, and the ray-cast penetration pattern only
distributes it: f_n,i = F * d_i / sum_j d_j. That is TacSL's law with k_n = F / sum_j d_j
(N/m) set each step, so the pad sum equals F and a pad the solver does not touch reads zero.

Shear channel. k_t = 0.1 N per mm/s of tangential slip, per taxel (TacSL's value, with v_t
in mm/s). The cap mu is the Coulomb coefficient PyBullet itself uses for that contact: the
product of the gel's and the touched link's lateral friction (Bullet's combination rule,
clamped at 10), dimensionless; for the gel (1.0) on a plug (0.8) it is 0.8. Each taxel's
shear is then at most mu * f_n,i, so the pad's net shear is at most mu * F. The shear is the
friction the object exerts on the gel: it points against the gel's sliding over the object.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KT = 0.1  # N per mm/s of tangential slip, per taxel
MAX_FRICTION = 10.0  # Bullet clamps the combined friction coefficient here (btManifoldResult)


def combined_friction(gel_friction: float, other_friction: float) -> float:
    """Coulomb coefficient Bullet applies between two bodies: the product of their lateral
    frictions, clamped to MAX_FRICTION."""
    return min(gel_friction * other_friction, MAX_FRICTION)


@dataclass(frozen=True)
class TaxelKinematics:
    """What the penalty model needs per taxel, all in the world frame."""

    penetration: np.ndarray  # (R, C) metres, >= 0
    normal: np.ndarray  # (R, C, 3) object surface normal
    relative_velocity: np.ndarray  # (R, C, 3) taxel velocity minus object velocity, m/s
    friction: np.ndarray  # (R, C) Coulomb coefficient with the touched link, dimensionless


def penalty_force_field(kinematics: TaxelKinematics, pad_force: float, sensor_rotation: np.ndarray) -> np.ndarray:
    """(R, C, 3) float32 [normal, shear_x, shear_y] in newtons, shear along the sensor x/y
    axes; the normal channel sums to `pad_force` (N) wherever any taxel penetrates."""
    penetration = kinematics.penetration
    total = float(penetration.sum())
    if pad_force <= 0.0 or total <= 0.0:
        return np.zeros(penetration.shape + (3,), dtype=np.float32)
    f_normal = pad_force * (penetration / total)
    velocity = kinematics.relative_velocity * 1e3
    n = kinematics.normal
    tangential = velocity - np.sum(velocity * n, axis=-1, keepdims=True) * n
    speed = np.linalg.norm(tangential, axis=-1)
    magnitude = np.minimum(KT * speed, kinematics.friction * f_normal)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(speed[..., None] > 1e-9, tangential / speed[..., None], 0.0)
    shear = -magnitude[..., None] * direction
    field = np.stack([f_normal, shear @ sensor_rotation[:, 0], shear @ sensor_rotation[:, 1]], axis=-1)
    return field.astype(np.float32)
