"""Where a task happens, and so how the front camera frames it and the point cloud is cropped.

A task's view is a box around its object and counterpart (socket, fixture, bins, ...),
including the space they move through during an episode. The front camera looks at the
box's centre from a fixed direction (in front of the robot, a little to its left, from
above), from just far enough for all eight corners of the box to lie in the picture; the
point cloud keeps only points inside the box (and above the table top). One definition,
one field on the task spec: a small socket and a 16 cm handwheel both fill the picture.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cw_server.sim.cameras import CameraPose
from cw_server.sim.pointcloud import Workspace

VIEW_AZIMUTH_DEG = 20.0  # from the world +x axis (facing the robot) towards +y
VIEW_ELEVATION_DEG = 30.0  # above the table plane
UP = np.array([0.0, 0.0, 1.0])
TABLE_CLEARANCE = 0.003  # m: the crop starts this far above the table top, so the table is not sampled


@dataclass(frozen=True)
class TaskView:
    # The default holds the insertion and disassembly sockets (+-5 cm about (0.5, 0)) with
    # the part above them, and the bulb and nut fixtures.
    centre: tuple[float, float, float] = (0.5, 0.0, 0.06)  # m, world frame
    half_size: tuple[float, float, float] = (0.075, 0.075, 0.06)

    def camera_pose(self, fov_deg: float) -> CameraPose:
        """The closest eye on the view direction (to 0.1 mm) that sees the whole box with a
        square image of `fov_deg`."""
        azimuth, elevation = np.deg2rad(VIEW_AZIMUTH_DEG), np.deg2rad(VIEW_ELEVATION_DEG)
        direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                              np.sin(elevation)])
        right = np.cross(-direction, UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, -direction)
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        corners = signs * np.asarray(self.half_size)  # relative to the centre
        limit = np.tan(np.deg2rad(fov_deg) / 2.0)

        def fits(distance: float) -> bool:
            relative = corners - distance * direction
            depth = relative @ -direction
            return bool(np.all(depth > 0) and np.all(np.abs(relative @ right) <= limit * depth)
                        and np.all(np.abs(relative @ up) <= limit * depth))

        near, far = 0.0, 10.0
        while far - near > 1e-4:
            middle = (near + far) / 2.0
            near, far = (near, middle) if fits(middle) else (middle, far)
        eye = np.asarray(self.centre) + far * direction
        return CameraPose(eye=tuple(float(v) for v in eye), target=self.centre, up=tuple(float(v) for v in UP))

    def workspace(self) -> Workspace:
        low = np.subtract(self.centre, self.half_size)
        high = np.add(self.centre, self.half_size)
        low[2] = max(low[2], TABLE_CLEARANCE)
        return Workspace(tuple(float(v) for v in low), tuple(float(v) for v in high))
