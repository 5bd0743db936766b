"""Pictures of observations: right shape and type, and they change when the data does."""
from __future__ import annotations

import pathlib

import numpy as np
import pytest
from PIL import Image

from cw_client.shared.modalities import (
    ALL_MODALITIES,
    FORCE_FIELD_SHAPE,
    MODALITY_SPECS,
    POINTCLOUD,
    WRIST,
    tactile_depth_key,
    tactile_force_field_key,
)
from cw_server.viz.figures import contact_sheet, modality_image, save_png

FIELD_KEY = tactile_force_field_key("right")


def _sample(key: str, rng: np.random.Generator) -> np.ndarray:
    """Plausible random data of the key's shape and dtype."""
    spec = MODALITY_SPECS[key]
    if spec.dtype == np.uint8:
        return rng.integers(0, 256, spec.shape, dtype=np.uint8)
    if key == POINTCLOUD:
        xyz = rng.uniform([0.4, -0.2, 0.0], [0.7, 0.2, 0.3], (spec.shape[0], 3))
        return np.concatenate([xyz, rng.uniform(0, 1, (spec.shape[0], 3))], 1).astype(np.float32)
    if key.startswith("tactile_depth"):
        return rng.uniform(0.0, 0.003, spec.shape).astype(np.float32)
    field = rng.normal(0.0, 0.3, spec.shape)
    field[..., 0] = np.abs(field[..., 0]) * 3
    return field.astype(np.float32)


def _field(normal: float, shear_x: float, shear_y: float) -> np.ndarray:
    field = np.zeros(FORCE_FIELD_SHAPE + (3,), dtype=np.float32)
    field[3:7, 4:10] = (normal, shear_x, shear_y)
    return field


@pytest.mark.parametrize("key", ALL_MODALITIES)
def test_every_key_gives_an_rgb_picture(key: str) -> None:
    image = modality_image(key, _sample(key, np.random.default_rng(0)))
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8


def test_rgb_images_are_shown_as_is() -> None:
    frame = _sample(WRIST, np.random.default_rng(1))
    np.testing.assert_array_equal(modality_image(WRIST, frame), frame)


def test_depth_uses_a_fixed_scale() -> None:
    key = tactile_depth_key("left")
    shallow = np.zeros(MODALITY_SPECS[key].shape, dtype=np.float32)
    shallow[100:200, 50:150] = 0.001
    deep = shallow * 3
    # A fitted scale would paint both contacts the same colour.
    assert not np.array_equal(modality_image(key, shallow)[150, 100],
                              modality_image(key, deep)[150, 100])


def test_force_field_is_at_least_280_by_200() -> None:
    height, width, _ = modality_image(FIELD_KEY, _field(0, 0, 0)).shape
    assert height >= 200 and width >= 280


def test_force_field_shows_normal_and_shear() -> None:
    empty = modality_image(FIELD_KEY, _field(0.0, 0.0, 0.0))
    pressed = modality_image(FIELD_KEY, _field(1.0, 0.0, 0.0))
    sheared = modality_image(FIELD_KEY, _field(1.0, 0.4, 0.2))
    assert not np.array_equal(empty, pressed)
    assert not np.array_equal(pressed, sheared)


def test_flipped_shear_draws_a_different_picture() -> None:
    right = modality_image(FIELD_KEY, _field(1.0, 0.4, 0.0))
    left = modality_image(FIELD_KEY, _field(1.0, -0.4, 0.0))
    assert not np.array_equal(right, left)


@pytest.mark.parametrize("shear, side", [((0.5, 0.0), "right"), ((-0.5, 0.0), "left"),
                                         ((0.0, 0.5), "down"), ((0.0, -0.5), "up")])
def test_shear_arrow_points_along_x_columns_and_y_rows(shear: tuple[float, float],
                                                       side: str) -> None:
    field = np.zeros(FORCE_FIELD_SHAPE + (3,), dtype=np.float32)
    field[5, 7, 1:] = shear
    centre = np.array([5.5, 7.5]) * 24  # (row, col) of the taxel centre, 24 px per taxel
    top, left = (centre - 48).astype(int)  # a window around the arrow, clear of the labels
    window = modality_image(FIELD_KEY, field)[top:top + 96, left:left + 96]
    offset = np.argwhere((window == 255).all(axis=2)).mean(axis=0) - 48
    expected = {"right": (0, 1), "left": (0, -1), "down": (1, 0), "up": (-1, 0)}[side]
    assert np.dot(offset, expected) > 5


def test_negligible_shear_draws_no_arrow() -> None:
    still = modality_image(FIELD_KEY, _field(1.0, 0.0, 0.0))
    jitter = modality_image(FIELD_KEY, _field(1.0, 1e-4, -1e-4))
    np.testing.assert_array_equal(still, jitter)


def test_moving_the_point_cloud_moves_the_dots() -> None:
    cloud = _sample(POINTCLOUD, np.random.default_rng(2))
    moved = cloud.copy()
    moved[:, 0] += 0.05
    before, after = modality_image(POINTCLOUD, cloud), modality_image(POINTCLOUD, moved)
    assert before.shape == after.shape
    assert not np.array_equal(before, after)
    # The dots shift right: the mean column of non-white pixels in the plot grows.
    def dot_columns(image: np.ndarray) -> float:
        coloured = np.argwhere((image < 200).any(axis=2) & (np.ptp(image, axis=2) > 30))
        return float(coloured[:, 1].mean())
    assert dot_columns(after) > dot_columns(before)


def test_points_on_the_workspace_edge_are_drawn() -> None:
    cloud = np.zeros(MODALITY_SPECS[POINTCLOUD].shape, dtype=np.float32)
    cloud[:] = (0.55, 0.0, 0.2, 1.0, 1.0, 1.0)  # white dots vanish on the white background
    blank = modality_image(POINTCLOUD, cloud)
    cloud[0] = (0.55, 0.0, 0.0, 1.0, 0.0, 0.0)  # a red point on the table, z = 0
    assert not np.array_equal(modality_image(POINTCLOUD, cloud), blank)


def test_contact_sheet_holds_every_cell() -> None:
    rng = np.random.default_rng(3)
    images = {key: modality_image(key, _sample(key, rng)) for key in ALL_MODALITIES}
    cell = 200
    sheet = contact_sheet(images, columns=4, cell=cell)
    rows = -(-len(images) // 4)
    assert sheet.dtype == np.uint8 and sheet.shape[2] == 3
    assert sheet.shape[1] == 4 * cell
    assert sheet.shape[0] % rows == 0 and sheet.shape[0] // rows > cell  # cell plus label
    wide = contact_sheet(images, columns=len(images), cell=cell)
    assert wide.shape[1] == len(images) * cell and wide.shape[0] == sheet.shape[0] // rows


def test_contact_sheet_keeps_aspect_by_padding() -> None:
    tall = np.full((300, 100, 3), 255, dtype=np.uint8)
    sheet = contact_sheet({"tall": tall}, columns=1, cell=150)
    body = sheet[-150:]
    assert (body[:, 75] == 255).all()  # the picture fills the height in the middle
    assert (body[:, 5] != 255).any()  # and leaves padding at the sides


@pytest.mark.parametrize("key, array", [
    ("no_such_key", np.zeros((256, 256, 3), dtype=np.uint8)),
    (WRIST, np.zeros((128, 128, 3), dtype=np.uint8)),
    (WRIST, np.zeros((256, 256, 3), dtype=np.float32)),
    (POINTCLOUD, np.zeros((1024, 3), dtype=np.float32)),
    (FIELD_KEY, np.zeros((14, 10, 3), dtype=np.float32)),
    (tactile_depth_key("right"), np.zeros((240, 320), dtype=np.float32)),
])
def test_bad_key_or_shape_raises(key: str, array: np.ndarray) -> None:
    with pytest.raises(ValueError):
        modality_image(key, array)


def test_contact_sheet_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        contact_sheet({})
    with pytest.raises(ValueError):
        contact_sheet({"gray": np.zeros((10, 10), dtype=np.uint8)})
    with pytest.raises(ValueError):
        contact_sheet({"ok": np.zeros((10, 10, 3), dtype=np.uint8)}, columns=0)


def test_save_png_round_trips_and_makes_folders(tmp_path: pathlib.Path) -> None:
    image = np.random.default_rng(4).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    path = tmp_path / "a" / "b" / "sheet.png"
    save_png(image, path)
    np.testing.assert_array_equal(np.asarray(Image.open(path).convert("RGB")), image)
