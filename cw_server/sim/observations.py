"""Computes exactly the observations an environment was created with.

Rendering dominates the cost of a step, so work is shared and skipped: each finger's
contact is queried once for its depth, RGB and force field, and nothing is computed for
modalities that were not requested.
"""
from __future__ import annotations

import numpy as np

from cw_client.shared.modalities import (
    FINGERS,
    FRONT,
    POINTCLOUD,
    WRIST,
    tactile_depth_key,
    tactile_force_field_key,
    tactile_rgb_key,
    validate_modalities,
)
from cw_server.sim.cameras import CameraSpec, HiddenLink, render, wrist_pose
from cw_server.sim.pointcloud import drawn_as_collided, links_outside, sample_pointcloud, scenery_outside
from cw_server.sim.tactile.sensor import TactileSensor
from cw_server.sim.view import TaskView
from cw_server.sim.world import World

CAMERA = CameraSpec()
# The point cloud comes from its own 192 x 192 RGB-D render of the front camera: renderer
# cost is mostly pixel fill (256 x 256: ~14 ms, 128 x 128: ~4 ms here), and 192 x 192 is
# the smallest square that leaves more than 1024 points in every task's crop when the
# hand is highest (insertion at reset: ~1400; 128 x 128 leaves ~610, repeated points).
# It never depends on whether `front` is also requested, so datasets stay consistent (and
# the two cannot share a render: different sizes). It leaves out the scenery the crop can
# neither see nor be hidden by (`pointcloud.scenery_outside`): the same cloud, at about a
# third of the render's cost.
POINTCLOUD_CAMERA = CameraSpec(width=192, height=192)
DEFAULT_VIEW = TaskView()


class ObservationSuite:
    """Renders the requested modalities of a world; the front camera and the point-cloud
    crop follow the task's view."""

    def __init__(self, modalities: tuple[str, ...] | list[str], view: TaskView = DEFAULT_VIEW) -> None:
        self.modalities = validate_modalities(tuple(modalities))
        self.front_pose = view.camera_pose(CAMERA.fov_deg)
        self.workspace = view.workspace()
        self._sensors: dict[str, TactileSensor] = {}
        self._scenery: tuple[HiddenLink, ...] | None = None
        self._robot_links: tuple[HiddenLink, ...] = ()
        self._robot = None

    def _built(self, world: World) -> None:
        if self._robot is not world.robot:  # the world was rebuilt: new body ids
            self._sensors, self._scenery, self._robot = {}, None, world.robot

    def _sensor(self, world: World, finger: str) -> TactileSensor:
        self._built(world)
        if finger not in self._sensors:
            self._sensors[finger] = TactileSensor(world, finger)
        return self._sensors[finger]

    def pointcloud_scenery(self, world: World) -> tuple[HiddenLink, ...]:
        """What the point-cloud render leaves out now: the scenery (`pointcloud.scenery_outside`,
        of the bodies that never move: not the robot, not a posed body; found once per
        build) and the robot's links that are where they cannot show in the crop or hide any
        of it (`pointcloud.links_outside`: the base and the upper arm, mostly)."""
        self._built(world)
        if self._scenery is None:
            client, moving = world.client, {world.robot.body, *world.scene.posed_bodies}
            bodies = [client.getBodyUniqueId(i) for i in range(client.getNumBodies())]
            self._scenery = scenery_outside(client, [b for b in bodies if b not in moving], self.front_pose.eye,
                                            self.workspace)
            self._robot_links = drawn_as_collided(client, world.robot.body)
        return self._scenery + links_outside(world.client, self._robot_links, self.front_pose.eye, self.workspace)

    def observe(self, world: World) -> dict[str, np.ndarray]:
        wanted = set(self.modalities)
        obs: dict[str, np.ndarray] = {}
        light = world.scene.light_color
        if FRONT in wanted:
            obs[FRONT] = render(world.client, CAMERA, self.front_pose, with_depth=False, light_color=light).rgb
        if POINTCLOUD in wanted:
            image = render(world.client, POINTCLOUD_CAMERA, self.front_pose, with_depth=True, light_color=light,
                           hidden=self.pointcloud_scenery(world))
            obs[POINTCLOUD] = sample_pointcloud(image, POINTCLOUD_CAMERA, self.workspace)
        if WRIST in wanted:
            position, orientation = world.robot.link_pose(world.robot.hand_link)
            rotation = np.array(world.client.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            obs[WRIST] = render(world.client, CAMERA, wrist_pose(position, rotation), with_depth=False,
                                light_color=light).rgb
        for finger in FINGERS:
            self._observe_finger(world, finger, wanted, obs)
        return {key: obs[key] for key in self.modalities}

    def _observe_finger(self, world: World, finger: str, wanted: set[str], obs: dict[str, np.ndarray]) -> None:
        depth_key, rgb_key, ff_key = tactile_depth_key(finger), tactile_rgb_key(finger), tactile_force_field_key(finger)
        if not wanted & {depth_key, rgb_key, ff_key}:
            return
        sensor = self._sensor(world, finger)
        snapshot = sensor.read_contact()
        if wanted & {depth_key, rgb_key}:
            depth = sensor.depth(snapshot)
            if depth_key in wanted:
                obs[depth_key] = depth
            if rgb_key in wanted:
                obs[rgb_key] = sensor.rgb(depth)
        if ff_key in wanted:
            obs[ff_key] = sensor.force_field(snapshot)
