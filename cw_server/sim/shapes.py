"""Bodies built from box primitives.

Boxes collide exactly in PyBullet, whereas meshes get a 1 mm margin and convex
decompositions change clearances, which breaks sub-millimetre fits. Each body is one
multibody whose base carries a compound of boxes.
"""
from __future__ import annotations

from dataclasses import dataclass

import pybullet
from pybullet_utils.bullet_client import BulletClient

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]
# createVisualShapeArray with more than 16 rgbaColors crashes PyBullet 3.2.7 (segfault).
MAX_BOXES_PER_SHAPE = 16


@dataclass(frozen=True)
class Box:
    """A box in the body frame: full extents, centre, (xyzw) orientation, and its own
    colour (None: the colour of the body it belongs to)."""

    size: Vec3
    center: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    rgba: RGBA | None = None


def box_about_z(size: Vec3, center: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0, rgba: RGBA | None = None) -> Box:
    """A box turned by `yaw` (rad) about the body's z axis."""
    return Box(size, center, tuple(pybullet.getQuaternionFromEuler([0.0, 0.0, yaw])), rgba)


def compound_shapes(client: BulletClient, boxes: list[Box], rgba: RGBA) -> tuple[int, int]:
    """One collision and one visual shape holding all `boxes` (for a base or a link)."""
    if not 0 < len(boxes) <= MAX_BOXES_PER_SHAPE:
        raise ValueError(f"a shape holds 1 to {MAX_BOXES_PER_SHAPE} boxes in PyBullet 3.2.7, got {len(boxes)}")
    half_extents = [[s / 2.0 for s in box.size] for box in boxes]
    centers = [list(box.center) for box in boxes]
    orientations = [list(box.orientation) for box in boxes]
    collision = client.createCollisionShapeArray(
        shapeTypes=[client.GEOM_BOX] * len(boxes), halfExtents=half_extents, collisionFramePositions=centers,
        collisionFrameOrientations=orientations,
    )
    visual = client.createVisualShapeArray(
        shapeTypes=[client.GEOM_BOX] * len(boxes), halfExtents=half_extents, visualFramePositions=centers,
        visualFrameOrientations=orientations, rgbaColors=[list(box.rgba or rgba) for box in boxes],
    )
    return collision, visual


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
    collision, visual = compound_shapes(client, boxes, rgba)
    body = client.createMultiBody(
        baseMass=mass, baseCollisionShapeIndex=collision, baseVisualShapeIndex=visual,
        basePosition=list(position), baseOrientation=list(orientation),
    )
    client.changeDynamics(
        body, -1, lateralFriction=friction, spinningFriction=0.001, rollingFriction=0.0,
        activationState=client.ACTIVATION_STATE_DISABLE_SLEEPING,
    )
    return body
