"""The point cloud stays in the workspace and moves with the plug."""
from __future__ import annotations

import numpy as np

from cw_client.modalities import POINTCLOUD
from cw_server.sim.pointcloud import Workspace


def _points_near(cloud: np.ndarray, centre: np.ndarray, radius: float = 0.015) -> int:
    return int((np.linalg.norm(cloud[:, :3] - centre, axis=1) < radius).sum())


def test_pointcloud_is_inside_the_workspace_with_colours_in_unit_range(pointcloud_env):
    obs, *_ = pointcloud_env.step(np.zeros(6))
    cloud = obs[POINTCLOUD]
    assert Workspace().contains(cloud[:, :3].astype(np.float64)).all()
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
