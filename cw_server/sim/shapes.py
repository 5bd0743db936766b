"""Bodies built from box primitives.

Boxes collide exactly in PyBullet, whereas meshes get a 1 mm margin and convex
decompositions change clearances, which breaks sub-millimetre fits. Each body is one
multibody whose base carries a compound of boxes.
"""
from __future__ import annotations

from dataclasses import dataclass

from pybullet_utils.bullet_client import BulletClient

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class Box:
    """A box in the body frame: full extents, centre and (xyzw) orientation."""

    size: Vec3
    center: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


def create_box_body(
    client: BulletClient,
    boxes: list[Box],
    position: Vec3,
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    mass: float = 0.0,
    rgba: RGBA = (0.6, 0.6, 0.6, 1.0),
    friction: float = 0.5,
) -> int:
    """Create a (static when mass is 0) body made of `boxes`; returns its body id."""
    half_extents = [[s / 2.0 for s in box.size] for box in boxes]
    centers = [list(box.center) for box in boxes]
    orientations = [list(box.orientation) for box in boxes]
    collision = client.createCollisionShapeArray(
        shapeTypes=[client.GEOM_BOX] * len(boxes), halfExtents=half_extents, collisionFramePositions=centers,
        collisionFrameOrientations=orientations,
    )
    visual = client.createVisualShapeArray(
        shapeTypes=[client.GEOM_BOX] * len(boxes), halfExtents=half_extents, visualFramePositions=centers,
        visualFrameOrientations=orientations, rgbaColors=[list(rgba)] * len(boxes),
    )
    body = client.createMultiBody(
        baseMass=mass, baseCollisionShapeIndex=collision, baseVisualShapeIndex=visual,
        basePosition=list(position), baseOrientation=list(orientation),
    )
    client.changeDynamics(
        body, -1, lateralFriction=friction, spinningFriction=0.001, rollingFriction=0.0,
        activationState=client.ACTIVATION_STATE_DISABLE_SLEEPING,
    )
    return body
