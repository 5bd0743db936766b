"""GelSight-like shading: flat gel is the background, presses shade by depth and direction."""
from __future__ import annotations

import numpy as np
import pytest

from cw_server.sim.tactile.optics import GelOptics

SHAPE = (320, 240)
MM_PER_PIXEL = 0.0625


@pytest.fixture(scope="module")
def optics() -> GelOptics:
    return GelOptics(SHAPE, MM_PER_PIXEL)


def sphere_press(radius_mm: float = 3.0, depth_mm: float = 0.5, shape: tuple[int, int] = SHAPE,
                 centre: tuple[float, float] | None = None) -> np.ndarray:
    """Indentation (metres) of a sphere pressed `depth_mm` into a flat gel."""
    rows, cols = shape
    cy, cx = centre if centre is not None else (rows / 2.0, cols / 2.0)
    r, c = np.mgrid[0:rows, 0:cols]
    rho2 = ((r - cy) ** 2 + (c - cx) ** 2) * MM_PER_PIXEL**2
    cap = np.sqrt(np.maximum(radius_mm**2 - rho2, 0.0)) - (radius_mm - depth_mm)
    return (np.maximum(cap, 0.0) * 1e-3).astype(np.float32)


def contact_radius_px(radius_mm: float, depth_mm: float) -> float:
    return np.sqrt(2.0 * radius_mm * depth_mm - depth_mm**2) / MM_PER_PIXEL


def diff(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    return np.abs(image.astype(np.int16) - background.astype(np.int16))


def test_flat_gel_renders_exactly_the_background(optics: GelOptics) -> None:
    background = optics.background
    assert background.shape == SHAPE + (3,) and background.dtype == np.uint8
    for dtype in (np.float32, np.float64):
        image = optics.render(np.zeros(SHAPE, dtype=dtype))
        assert image.shape == SHAPE + (3,) and image.dtype == np.uint8
        np.testing.assert_array_equal(image, background)


def test_background_is_a_copy(optics: GelOptics) -> None:
    optics.background[:] = 0
    optics.render(np.zeros(SHAPE))[:] = 0
    assert optics.background.any()
    np.testing.assert_array_equal(optics.render(np.zeros(SHAPE)), optics.background)


def test_background_is_a_smooth_mid_range_tint(optics: GelOptics) -> None:
    background = optics.background.astype(np.float64)
    assert 60 < background.mean() < 200
    assert np.abs(np.diff(background, axis=0)).max() <= 2
    assert np.abs(np.diff(background, axis=1)).max() <= 2


def test_sphere_changes_contact_and_leaves_far_pixels_alone(optics: GelOptics) -> None:
    image = optics.render(sphere_press(3.0, 0.5))
    changed = diff(image, optics.background).max(axis=2) > 0
    r, c = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    dist = np.hypot(r - SHAPE[0] / 2.0, c - SHAPE[1] / 2.0)
    a = contact_radius_px(3.0, 0.5)
    assert changed[dist < a].mean() > 0.5
    assert not changed[dist > a + 5].any()


def test_deeper_press_differs_more_from_background(optics: GelOptics) -> None:
    background = optics.background
    totals = [diff(optics.render(sphere_press(3.0, d)), background).sum()
              for d in (0.1, 0.25, 0.5, 1.0)]
    assert all(a < b for a, b in zip(totals, totals[1:], strict=False)), totals


def test_shading_depends_on_the_slope_direction(optics: GelOptics) -> None:
    image = optics.render(sphere_press(3.0, 0.5)).astype(np.int16)
    cy, cx = SHAPE[0] // 2, SHAPE[1] // 2
    off = int(0.7 * contact_radius_px(3.0, 0.5))
    # Opposite sides of the imprint tilt opposite ways, so they see the lights differently.
    for (dy, dx) in ((0, off), (off, 0)):
        one_side = image[cy + dy, cx + dx]
        other_side = image[cy - dy, cx - dx]
        assert np.abs(one_side - other_side).max() > 30, (one_side, other_side)


def test_contact_at_the_image_edge(optics: GelOptics) -> None:
    image = optics.render(sphere_press(3.0, 0.5, centre=(0.0, 0.0)))
    changed = diff(image, optics.background).max(axis=2) > 0
    assert changed[:10, :10].any()
    a = contact_radius_px(3.0, 0.5)
    assert not changed[int(a) + 5:].any() and not changed[:, int(a) + 5:].any()


def test_portrait_sensor_is_the_calibration_frame_turned(optics: GelOptics) -> None:
    """A portrait sensor must be a rotated landscape one, not a mirrored one."""
    landscape = GelOptics((240, 320), MM_PER_PIXEL)
    press = sphere_press(3.0, 0.5, shape=(240, 320), centre=(100.0, 140.0))
    turned = np.rot90(landscape.render(press), k=-1)
    portrait = optics.render(np.ascontiguousarray(np.rot90(press, k=-1)))
    assert diff(portrait, turned).mean() < 0.1
    np.testing.assert_array_equal(optics.background, np.rot90(landscape.background, k=-1))


@pytest.mark.parametrize("bad_shape", [(240, 320), (320, 240, 1), (320,)])
def test_wrong_shape_raises(optics: GelOptics, bad_shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError):
        optics.render(np.zeros(bad_shape))


@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_non_finite_input_raises(optics: GelOptics, bad_value: float) -> None:
    press = sphere_press()
    press[200, 30] = bad_value
    with pytest.raises(ValueError):
        optics.render(press)
