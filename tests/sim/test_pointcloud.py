"""The point cloud stays in the task's crop, shows the task and moves with the plug."""
from __future__ import annotations

import numpy as np

from cw_client.shared.modalities import POINTCLOUD
from cw_server.sim.framing import pointcloud_counts, task_segments
from cw_server.sim.observations import POINTCLOUD_CAMERA


def _points_near(cloud: np.ndarray, centre: np.ndarray, radius: float = 0.015) -> int:
    return int((np.linalg.norm(cloud[:, :3] - centre, axis=1) < radius).sum())


def test_pointcloud_is_inside_the_workspace_with_colours_in_unit_range(pointcloud_env):
    obs, *_ = pointcloud_env.step(np.zeros(6))
    cloud = obs[POINTCLOUD]
    assert pointcloud_env.task.spec.view.workspace().contains(cloud[:, :3].astype(np.float64)).all()
    assert cloud[:, 3:].min() >= 0.0 and cloud[:, 3:].max() <= 1.0
    assert len(np.unique(cloud[:, :3], axis=0)) > 900, "farthest-point samples are distinct"


def test_pointcloud_follows_the_plug(pointcloud_env):
    env = pointcloud_env
    before_plug = env.world.object_pose()[:3]
    before = env.step(np.zeros(6))[0][POINTCLOUD]
    for _ in range(5):
        obs, *_ = env.step(np.array([0.0, 1.0, 0.0, 0, 0, 0]))
    after_plug = env.world.object_pose()[:3]
    after = obs[POINTCLOUD]
    assert after_plug[1] - before_plug[1] > 0.04, "the hand carried the plug sideways"
    assert _points_near(before, before_plug) >= 5
    assert _points_near(after, after_plug) >= 5
    assert _points_near(after, before_plug) < _points_near(before, before_plug)


def test_a_tenth_of_the_points_lie_on_the_plug_and_socket_at_reset(pointcloud_env):
    env = pointcloud_env
    env.reset(seed=0)
    world = env.world
    (plug,), counterpart = task_segments(world)
    assert plug == env.scene.plug and counterpart == {env.scene.socket}, "segments name the task's own bodies"
    counts = pointcloud_counts(world, POINTCLOUD_CAMERA, env.suite.front_pose, env.suite.workspace)
    assert counts.total == 1024 and counts.distinct == 1024, "the crop holds more than 1024 points"
    assert counts.object >= 30 and counts.counterpart >= 30
    assert counts.object + counts.counterpart >= 0.1 * counts.total
    cloud = env.suite.observe(world)[POINTCLOUD]
    assert _points_near(cloud, world.object_pose()[:3], radius=0.02) >= 30, "independent check: near the plug's pose"
