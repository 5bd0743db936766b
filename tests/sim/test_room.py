"""The floor and walls around the table: a dropped or thrown part comes to rest in the room,
and the cameras see nothing of it."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server import make_env
from cw_server.sim.faults import detect_fault
from cw_server.sim.world import FLOOR_Z, ROOM_HALF_WIDTH

TABLE_CENTRE_X = 0.45


@pytest.fixture
def env():
    env = make_env("exploration_sorting_normal", modalities=("front", "wrist", "pointcloud"), seed=0)
    env.reset()
    yield env
    env.close()


def _throw(env, position, velocity, control_steps: int) -> tuple[np.ndarray, float]:
    """Put the free cube at `position` with `velocity`, let physics run; (pose, speed) after."""
    client, cube = env.world.client, env.world.scene.object_body
    client.resetBasePositionAndOrientation(cube, position, [0, 0, 0, 1])
    client.resetBaseVelocity(cube, velocity, [0, 0, 0])
    for _ in range(control_steps):
        env.world.motion_reference = env.world.tracked_poses()  # what World.step does before advancing
        env.world.advance()
        assert detect_fault(env.world) is None
    pose = np.concatenate(client.getBasePositionAndOrientation(cube))
    return pose, float(np.linalg.norm(client.getBaseVelocity(cube)[0]))


def test_a_part_dropped_off_the_table_rests_on_the_floor_below(env):
    pose, speed = _throw(env, [1.1, 0.0, 0.1], [0, 0, 0], control_steps=30)
    lowest = env.world.client.getAABB(env.world.scene.object_body)[0][2]
    assert lowest == pytest.approx(FLOOR_Z, abs=1e-3)  # lying on the floor, not falling through it
    assert speed < 1e-3
    assert np.linalg.norm(pose[:2] - [1.1, 0.0]) < 0.05  # straight down, where it was dropped


def test_a_part_sliding_across_the_floor_stops_at_the_wall(env):
    wall = TABLE_CENTRE_X + ROOM_HALF_WIDTH
    start = [wall - 0.2, 0.0, FLOOR_Z + 0.016]
    pose, speed = _throw(env, start, [3.0, 0.0, 0.0], control_steps=20)  # friction alone would need 0.76 m
    assert pose[0] < wall - 0.015 + 1e-3
    assert pose[2] == pytest.approx(FLOOR_Z + 0.015, abs=0.005) and speed < 0.05


def test_the_cameras_see_nothing_of_the_room(env):
    with_room = env.suite.observe(env.world)
    env.world.client.removeBody(env.world.room)
    without_room = env.suite.observe(env.world)
    for key, value in with_room.items():
        np.testing.assert_array_equal(value, without_room[key], err_msg=key)
