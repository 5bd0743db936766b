"""Exact ray casting against box primitives, checked against hand-computed geometry."""
from __future__ import annotations

import numpy as np

from cw_server.sim.tactile.gel import BoxShape, GelSpec, cast_rays

SPEC = GelSpec()


def _box(center, half, rotation: np.ndarray | None = None) -> BoxShape:
    rotation = np.eye(3) if rotation is None else rotation
    return BoxShape(body=0, link=-1, center=np.array(center, float), rotation=rotation,
                    half_extents=np.array(half, float))


def _about_y(degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_a_flat_face_in_front_of_the_gel_is_found_at_its_distance():
    xs, ys = SPEC.grid((10, 14))
    # Face at z = surface + 0.5 mm, covering the left half of the columns only.
    box = _box([-0.004, 0.0, SPEC.surface_distance + 0.0005 + 0.005], [0.004, 0.02, 0.005])
    hits = cast_rays(xs, ys, np.zeros(3), np.eye(3), [box], SPEC, with_normals=True)
    covered = xs < 0.0
    np.testing.assert_allclose(hits.distance[:, covered], 0.0005, atol=1e-12)
    assert np.isinf(hits.distance[:, ~covered]).all()
    assert (hits.shape_index[:, covered] == 0).all() and (hits.shape_index[:, ~covered] == -1).all()
    np.testing.assert_allclose(hits.normal[:, covered],
                               np.broadcast_to([0.0, 0.0, -1.0], hits.normal[:, covered].shape))


def test_a_tilted_box_gives_a_sloped_distance_and_a_tilted_normal():
    xs, ys = SPEC.grid((10, 14))
    tilt = _about_y(10.0)
    box = _box([0.0, 0.0, SPEC.surface_distance + 0.01], [0.02, 0.02, 0.01], tilt)
    hits = cast_rays(xs, ys, np.zeros(3), np.eye(3), [box], SPEC, with_normals=True)
    slope = np.diff(hits.distance[0]) / np.diff(xs)
    np.testing.assert_allclose(slope, -np.tan(np.deg2rad(10.0)), rtol=1e-6)
    np.testing.assert_allclose(hits.normal[0, 0], -tilt[:, 2], atol=1e-12)


def test_the_nearest_of_two_boxes_wins_and_penetration_is_negative():
    xs, ys = SPEC.grid((10, 14))
    far = _box([0.0, 0.0, SPEC.surface_distance + 0.006], [0.02, 0.02, 0.001])
    near = _box([0.0, 0.0, SPEC.surface_distance + 0.0008], [0.02, 0.02, 0.001])  # 0.2 mm into the gel
    hits = cast_rays(xs, ys, np.zeros(3), np.eye(3), [far, near], SPEC, with_normals=False)
    np.testing.assert_allclose(hits.distance, -0.0002, atol=1e-12)
    assert (hits.shape_index == 1).all()


def test_push_depth_follows_tactos_linear_saturating_rule():
    assert SPEC.push_depth(0.0) == 0.0
    assert np.isclose(SPEC.push_depth(50.0), SPEC.push_max_depth / 2)
    assert SPEC.push_depth(500.0) == SPEC.push_max_depth


def test_boxes_beyond_reach_are_skipped_but_nearer_ones_are_not():
    xs, ys = SPEC.grid((10, 14))
    box = _box([0.0, 0.0, SPEC.surface_distance + 0.003 + 0.001], [0.02, 0.02, 0.001])  # face 3 mm away
    assert np.isinf(cast_rays(xs, ys, np.zeros(3), np.eye(3), [box], SPEC, False, reach=0.002).distance).all()
    np.testing.assert_allclose(cast_rays(xs, ys, np.zeros(3), np.eye(3), [box], SPEC, False, reach=0.004).distance,
                               0.003)


def _about_x(degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_the_depth_cast_skips_boxes_its_rays_cannot_enter_within_reach_and_the_indentation_stays():
    xs, ys = SPEC.grid((32, 24))
    near = _box([0.001, 0.0, SPEC.surface_distance + 0.0008], [0.004, 0.004, 0.001], _about_y(30.0))  # 0.2 mm in
    # A tilted floor, like the room's seen from a pad: its footprint covers the pad and the
    # rays meet it, but a metre away.
    floor = _box([0.0, -0.6, 0.3], [2.0, 0.05, 2.0], _about_x(-30.0))
    behind = _box([0.0, 0.0, -0.01], [0.02, 0.02, 0.002])  # wholly behind the rays' start
    reach = 0.002
    everything = cast_rays(xs, ys, np.zeros(3), np.eye(3), [floor, near, behind], SPEC, True, reach=reach)
    assert (everything.shape_index == 0).any(), "with normals every box any ray meets is kept"
    alone = cast_rays(xs, ys, np.zeros(3), np.eye(3), [near], SPEC, False, reach=reach)
    depth = cast_rays(xs, ys, np.zeros(3), np.eye(3), [floor, near, behind], SPEC, False, reach=reach)
    assert set(np.unique(depth.shape_index)) == {-1, 1}, "the depth cast skips the floor and the box behind"
    indentation = np.clip(reach - depth.distance, 0.0, None)
    np.testing.assert_array_equal(indentation, np.clip(reach - alone.distance, 0.0, None))
    pressed = everything.shape_index == 1
    np.testing.assert_array_equal(everything.distance[pressed], depth.distance[pressed])
