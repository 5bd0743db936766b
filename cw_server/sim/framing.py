"""How much of the front camera and the point cloud shows the task: pixels and points on
the manipulated object and on its counterpart (socket, fixture, bins, base, ...).

The object is the scene's object frame (body, link). The counterpart is every other frame
of the bodies the task's scene added, except room scenery (any body over SCENERY_SIZE
across, such as the sorting tasks' back wall). Pixels are told apart by the renderer's
segmentation mask, which codes a pixel as body id + ((link index + 1) << 24).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cw_server.sim.cameras import CameraPose, CameraSpec, render
from cw_server.sim.pointcloud import Workspace, sample_pixels
from cw_server.sim.world import World

SCENERY_SIZE = 0.5  # m


def segment_code(body: int, link: int) -> int:
    return body + ((link + 1) << 24)


def task_segments(world: World) -> tuple[set[int], set[int]]:
    """Segmentation codes of the object frame and of its counterpart's frames."""
    client, scene = world.client, world.scene
    obj = segment_code(scene.object_body, scene.object_link)
    bodies = [client.getBodyUniqueId(i) for i in range(client.getNumBodies())]
    counterpart = set()
    for body in bodies:
        if body in (world.table, world.robot.body):
            continue
        low, high = client.getAABB(body)
        if max(np.subtract(high, low)) > SCENERY_SIZE:
            continue
        counterpart |= {segment_code(body, link) for link in range(-1, client.getNumJoints(body))}
    return {obj}, counterpart - {obj}


@dataclass(frozen=True)
class FramingCounts:
    object: int
    counterpart: int
    total: int
    distinct: int  # different pixels among `total` (a point cloud repeats points when its crop holds too few)

    @property
    def task_fraction(self) -> float:
        return (self.object + self.counterpart) / self.total


def _count(codes: np.ndarray, world: World, distinct: int) -> FramingCounts:
    obj, counterpart = task_segments(world)
    return FramingCounts(int(np.isin(codes, list(obj)).sum()), int(np.isin(codes, list(counterpart)).sum()),
                         int(codes.size), distinct)


def image_counts(world: World, spec: CameraSpec, pose: CameraPose) -> FramingCounts:
    """Pixels of a camera image on the object and on its counterpart."""
    image = render(world.client, spec, pose, with_depth=False, with_segmentation=True)
    return _count(image.segmentation.ravel(), world, image.segmentation.size)


def pointcloud_counts(world: World, spec: CameraSpec, pose: CameraPose, workspace: Workspace) -> FramingCounts:
    """Points of the point cloud (as `sample_pointcloud` picks them) on the object and its counterpart."""
    image = render(world.client, spec, pose, with_depth=True, with_segmentation=True)
    pixels = sample_pixels(image, spec, workspace)
    return _count(image.segmentation.ravel()[pixels], world, len(np.unique(pixels)))
