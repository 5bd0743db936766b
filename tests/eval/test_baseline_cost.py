"""What made baselines cheap changed no score: rendering what a baseline does not read
leaves its records as they are, and the centroid servo's grid search finds exactly the
points the dense distance matrix finds (benchmarks/bench_baselines.py measures the cost)."""
from __future__ import annotations

import numpy as np
import pytest

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server import make_env
from cw_server.data.pairs import goal_observation, load_pairs, restore_pair
from cw_server.eval.baselines import CENTROID_RADIUS_M, centroid_difference
from cw_server.eval.players import BaselinePlayer

RENDERED = (POINTCLOUD, tactile_force_field_key("right"))  # a camera render and a tactile contact query


def _dense(points: np.ndarray, goal: np.ndarray, radius: float = CENTROID_RADIUS_M) -> np.ndarray:
    """The servo's rule with the whole distance matrix: the definition the grid must meet."""
    distance = np.linalg.norm(goal[:, None, :] - points[None, :, :], axis=2)
    missing, surplus = distance.min(axis=1) > radius, distance.min(axis=0) > radius
    if not missing.any() or not surplus.any():
        return np.zeros(3)
    return goal[missing].mean(axis=0) - points[surplus].mean(axis=0)


def _rendered_clouds(task_id: str, steps: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """A pair's goal cloud and the clouds of a few random steps from its start."""
    env = make_env(task_id, modalities=(POINTCLOUD,))
    try:
        pair = load_pairs(task_id).with_offset(24)[0]
        goal = goal_observation(env, pair)[POINTCLOUD]
        obs, _ = restore_pair(env, pair)
        clouds, rng = [obs[POINTCLOUD]], np.random.default_rng(0)
        for _ in range(steps):
            clouds.append(env.step(rng.uniform(-1, 1, env.action_space.shape))[0][POINTCLOUD])
    finally:
        env.close()
    return goal[:, :3].astype(float), [c[:, :3].astype(float) for c in clouds]


@pytest.mark.parametrize("task_id", ["insertion_usb", "disassembly_lidded_loose"])
def test_the_centroid_rule_on_rendered_clouds_is_the_dense_matrix_s_bit_for_bit(task_id):
    goal, clouds = _rendered_clouds(task_id, steps=3)
    for points in clouds + [goal]:
        np.testing.assert_array_equal(centroid_difference(points, goal), _dense(points, goal))
    assert centroid_difference(clouds[0], goal).any()  # the clouds differ: the masks were put to work


def test_the_centroid_rule_at_the_radius_itself_is_the_dense_matrix_s():
    """Points placed at the radius, a rounding error either side of it and well inside and
    outside, in random directions and along an axis: every comparison is the dense one."""
    rng, near = np.random.default_rng(0), {True: 0, False: 0}  # near the radius: inside, outside
    for _ in range(50):
        goal = rng.uniform(-0.1, 0.1, (200, 3))
        directions = rng.normal(size=(200, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        scale = rng.choice([1.0, 1 - 1e-15, 1 + 1e-15, 0.5, 2.0], size=(200, 1))
        points = np.concatenate([goal + CENTROID_RADIUS_M * scale * directions,
                                 goal[:40] + [CENTROID_RADIUS_M, 0.0, 0.0]])
        distance = np.linalg.norm(goal[:, None, :] - points[None, :, :], axis=2)
        edge = np.abs(distance - CENTROID_RADIUS_M) <= 4 * np.spacing(CENTROID_RADIUS_M)
        near[True] += int((edge & (distance <= CENTROID_RADIUS_M)).sum())
        near[False] += int((edge & (distance > CENTROID_RADIUS_M)).sum())
        np.testing.assert_array_equal(centroid_difference(points, goal), _dense(points, goal))
    assert min(near.values()) > 10, near  # the radius itself was probed from both sides


@pytest.mark.parametrize("name", ["random", "reach", "centroid"])
def test_rendering_what_a_baseline_does_not_read_changes_no_record(name):
    pairs = load_pairs("insertion_usb")
    chosen = [pairs.with_offset(12)[0], pairs.with_offset(24)[1]]
    played = {}
    for render in ((), RENDERED):
        player = BaselinePlayer(name, "insertion_usb", render=render)
        try:
            assert set(player.env.modalities) == set(player.baseline.modalities) | set(render)
            played[render] = player.play(0, chosen)
        finally:
            player.close()
    assert played[()] == played[RENDERED]
    assert sum(r["steps"] for r in played[()]) >= 2
