"""Pictures of observations, for people to look at (debugging, reports, issue threads).

Every picture is an (H, W, 3) uint8 RGB array so that pictures of different modalities
can be tiled into one contact sheet and written with pillow. Scales are fixed rather than
fitted to each frame: a reader comparing two frames (or two fingers) must be able to trust
that the same colour means the same indentation or force.
"""
from __future__ import annotations

import pathlib
from collections.abc import Callable

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from cw_client.shared.modalities import (
    FINGERS,
    FRONT,
    MODALITY_SPECS,
    POINTCLOUD,
    WRIST,
    tactile_depth_key,
    tactile_force_field_key,
    tactile_rgb_key,
)

# Fixed scales, so that colours and arrow lengths are comparable across frames.
DEPTH_RANGE_M = 0.003  # tactile depth colour map spans 0..3 mm
NORMAL_RANGE_N = 2.0  # force-field heat map spans 0..2 N per taxel
SHEAR_N_PER_TAXEL = 0.5  # an arrow one taxel long means 0.5 N of shear
SHEAR_MIN_N = 0.05  # below this an arrow is a dot (< 3 px) that only clutters the picture
TAXEL_PX = 24  # 10x14 taxels -> 240x336 pixels, above the 200x280 minimum

# Workspace box (metres, world frame) fixing the point-cloud axes.
WORKSPACE_M = {"x": (0.3, 0.8), "y": (-0.3, 0.3), "z": (0.0, 0.4)}
CLOUD_PX_PER_M = 320  # same scale on every axis, so shapes are not distorted
CLOUD_DOT_RADIUS_PX = 1  # each point is a (2r+1)-pixel square

# Eleven evenly spaced samples of matplotlib's viridis: perceptually uniform and
# readable in grey scale, without depending on matplotlib.
_VIRIDIS = np.array(
    [
        (68, 1, 84), (72, 36, 117), (65, 68, 135), (53, 95, 141), (42, 120, 142),
        (33, 145, 140), (34, 168, 132), (68, 191, 112), (122, 209, 81), (189, 223, 38),
        (253, 231, 37),
    ],
    dtype=np.float64,
)

_TEXT_PX = 12
_FONT = ImageFont.load_default(size=_TEXT_PX)
_LEGEND_PX = 20  # height of the strip under a picture that holds its scale


def colormap(values: np.ndarray) -> np.ndarray:
    """Map values in [0, 1] (clipped) to viridis RGB uint8, one colour per value."""
    t = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)
    pos = np.linspace(0.0, 1.0, len(_VIRIDIS))
    channels = [np.interp(t, pos, _VIRIDIS[:, c]) for c in range(3)]
    return np.round(np.stack(channels, axis=-1)).astype(np.uint8)


def _text(draw: ImageDraw.ImageDraw, xy: tuple[int, int], text: str) -> None:
    """Write white text on a black box, so it stays readable on any colour."""
    left, top, right, bottom = draw.textbbox(xy, text, font=_FONT)
    draw.rectangle((left - 2, top - 2, right + 2, bottom + 2), fill=(0, 0, 0))
    draw.text(xy, text, fill=(255, 255, 255), font=_FONT)


def _with_legend(picture: np.ndarray, text: str) -> np.ndarray:
    """Append a strip under the picture with a colour bar and the scale it encodes."""
    height, width, _ = picture.shape
    strip = Image.new("RGB", (width, _LEGEND_PX), (0, 0, 0))
    bar_w = width // 3
    bar = colormap(np.linspace(0.0, 1.0, bar_w))[None].repeat(_LEGEND_PX - 8, axis=0)
    strip.paste(Image.fromarray(bar), (4, 4))
    ImageDraw.Draw(strip).text((bar_w + 10, 3), text, fill=(255, 255, 255), font=_FONT)
    return np.concatenate([picture, np.asarray(strip)], axis=0)


def _rgb_picture(array: np.ndarray) -> np.ndarray:
    """Camera images are already pictures."""
    return array.copy()


def _depth_picture(depth: np.ndarray) -> np.ndarray:
    """Gel indentation on the fixed 0..3 mm scale, labelled with the frame's maximum."""
    image = Image.fromarray(colormap(depth / DEPTH_RANGE_M))
    _text(ImageDraw.Draw(image), (4, 4), f"max {float(np.nanmax(depth)) * 1e3:.2f} mm")
    return _with_legend(np.asarray(image), f"scale 0 to {DEPTH_RANGE_M * 1e3:g} mm")


def _draw_arrow(draw: ImageDraw.ImageDraw, start: np.ndarray, end: np.ndarray) -> None:
    """A white arrow outlined in black, visible over every heat-map colour."""
    direction = (end - start) / np.linalg.norm(end - start)
    normal = np.array([-direction[1], direction[0]])
    head = min(6.0, 0.5 * float(np.linalg.norm(end - start)))
    barbs = [tuple(end - head * direction + s * 0.6 * head * normal) for s in (1, -1)]
    tip, tail = tuple(end), tuple(start)
    for colour, width in (((0, 0, 0), 4), ((255, 255, 255), 2)):
        draw.line([tail, tip], fill=colour, width=width)
        draw.line([barbs[0], tip, barbs[1]], fill=colour, width=width)


def _force_field_picture(field: np.ndarray) -> np.ndarray:
    """Normal force as taxel blocks on a fixed 0..2 N scale, shear as one arrow per taxel."""
    blocks = colormap(field[..., 0] / NORMAL_RANGE_N)
    image = Image.fromarray(blocks.repeat(TAXEL_PX, axis=0).repeat(TAXEL_PX, axis=1))
    draw = ImageDraw.Draw(image)
    px_per_newton = TAXEL_PX / SHEAR_N_PER_TAXEL
    for row, col in np.argwhere(np.hypot(field[..., 1], field[..., 2]) >= SHEAR_MIN_N):
        centre = (np.array([col, row]) + 0.5) * TAXEL_PX
        shear = field[row, col, 1:3].astype(np.float64)  # (x along columns, y down rows)
        _draw_arrow(draw, centre, centre + shear * px_per_newton)
    _text(draw, (4, 4), f"max normal {float(np.nanmax(field[..., 0])):.2f} N")
    legend = f"normal 0 to {NORMAL_RANGE_N:g} N, arrow 1 taxel = {SHEAR_N_PER_TAXEL:g} N"
    return _with_legend(np.asarray(image), legend)


def _scatter_panel(points: np.ndarray, colours: np.ndarray, axes: tuple[str, str],
                   depth: np.ndarray) -> np.ndarray:
    """One orthographic view: dots in their own colour on white, far points drawn first."""
    (h_lo, h_hi), (v_lo, v_hi) = WORKSPACE_M[axes[0]], WORKSPACE_M[axes[1]]
    plot_w = round((h_hi - h_lo) * CLOUD_PX_PER_M)
    plot_h = round((v_hi - v_lo) * CLOUD_PX_PER_M)
    left, top, right, bottom = 40, 28, 16, 34  # margins for title, ticks and axis names
    canvas = np.full((top + plot_h + bottom, left + plot_w + right, 3), 255, dtype=np.uint8)
    inside = ((points[:, 0] >= h_lo) & (points[:, 0] <= h_hi)
              & (points[:, 1] >= v_lo) & (points[:, 1] <= v_hi))
    # Clipping keeps points on the range's edge (a table at z = 0) inside the frame.
    cols = np.clip(np.round((points[:, 0] - h_lo) * CLOUD_PX_PER_M), 0, plot_w - 1)
    rows = np.clip(np.round((v_hi - points[:, 1]) * CLOUD_PX_PER_M), 0, plot_h - 1)
    cols, rows = cols.astype(int) + left, rows.astype(int) + top
    order = np.argsort(depth[inside], kind="stable")
    rows, cols, rgb = rows[inside][order], cols[inside][order], colours[inside][order]
    r = CLOUD_DOT_RADIUS_PX
    for d_row in range(-r, r + 1):
        for d_col in range(-r, r + 1):
            canvas[rows + d_row, cols + d_col] = rgb  # margins absorb the overhang
    image = Image.fromarray(canvas)
    _draw_axes(ImageDraw.Draw(image), axes, (left, top, plot_w, plot_h))
    return np.asarray(image)


def _ticks(low: float, high: float) -> np.ndarray:
    """Tick values every 0.1 m, rounded so that none reads as "-0.0"."""
    return np.round(np.arange(low, high + 1e-9, 0.1), 1) + 0.0


def _draw_axes(draw: ImageDraw.ImageDraw, axes: tuple[str, str],
               box: tuple[int, int, int, int]) -> None:
    """Thin frame with a tick and label every 0.1 m, axis names and the view's title."""
    left, top, width, height = box
    grey, black = (150, 150, 150), (0, 0, 0)
    draw.rectangle((left - 1, top - 1, left + width, top + height), outline=grey)
    (h_lo, h_hi), (v_lo, v_hi) = WORKSPACE_M[axes[0]], WORKSPACE_M[axes[1]]
    for value in _ticks(h_lo, h_hi):
        x = left + round((value - h_lo) * CLOUD_PX_PER_M)
        draw.line([(x, top + height), (x, top + height + 3)], fill=grey)
        draw.text((x, top + height + 4), f"{value:.1f}", fill=black, font=_FONT, anchor="mt")
    for value in _ticks(v_lo, v_hi):
        y = top + round((v_hi - value) * CLOUD_PX_PER_M)
        draw.line([(left - 4, y), (left - 1, y)], fill=grey)
        draw.text((left - 6, y), f"{value:.1f}", fill=black, font=_FONT, anchor="rm")
    draw.text((left + width // 2, top + height + 18), f"{axes[0]} [m]", fill=black,
              font=_FONT, anchor="mt")
    draw.text((left, top - 10), f"{axes[1]} [m]", fill=black, font=_FONT, anchor="rb")
    draw.text((left + width, top - 10), f"view {axes[0]}-{axes[1]}", fill=black, font=_FONT,
              anchor="rb")


def _pointcloud_picture(cloud: np.ndarray) -> np.ndarray:
    """Top (x-y) and front (x-z) views side by side, on the fixed workspace axes."""
    cloud = cloud[np.isfinite(cloud).all(axis=1)]
    xyz = cloud[:, :3].astype(np.float64)
    rgb = np.round(np.clip(cloud[:, 3:6], 0.0, 1.0) * 255).astype(np.uint8)
    # Top view looks down, so higher points hide lower ones; the front view looks along
    # +y from y < 0, so points with smaller y hide those behind them.
    top = _scatter_panel(xyz[:, [0, 1]], rgb, ("x", "y"), xyz[:, 2])
    front = _scatter_panel(xyz[:, [0, 2]], rgb, ("x", "z"), -xyz[:, 1])
    height = max(top.shape[0], front.shape[0])
    return np.concatenate([_pad(top, height, top.shape[1]), _pad(front, height, front.shape[1])],
                          axis=1)


def _pad(picture: np.ndarray, height: int, width: int, fill: int = 255) -> np.ndarray:
    """Centre the picture on a canvas of the given size, so tiles line up."""
    canvas = np.full((height, width, 3), fill, dtype=np.uint8)
    top, left = (height - picture.shape[0]) // 2, (width - picture.shape[1]) // 2
    canvas[top:top + picture.shape[0], left:left + picture.shape[1]] = picture
    return canvas


_PICTURES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    WRIST: _rgb_picture,
    FRONT: _rgb_picture,
    POINTCLOUD: _pointcloud_picture,
    **{tactile_rgb_key(f): _rgb_picture for f in FINGERS},
    **{tactile_depth_key(f): _depth_picture for f in FINGERS},
    **{tactile_force_field_key(f): _force_field_picture for f in FINGERS},
}


def modality_image(key: str, array: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 picture of one observation, chosen by key.

    Raises ValueError for an unknown key, a shape other than the key's spec, or a camera
    image that is not uint8 (its intensity scale would be a guess).
    """
    if key not in _PICTURES:
        raise ValueError(f"no picture for unknown key {key!r}; known: {sorted(_PICTURES)}")
    array = np.asarray(array)
    spec = MODALITY_SPECS[key]
    if array.shape != spec.shape:
        raise ValueError(f"{key} has shape {array.shape}, expected {spec.shape}")
    if spec.dtype == np.uint8 and array.dtype != np.uint8:
        raise ValueError(f"{key} has dtype {array.dtype}, expected uint8")
    return _PICTURES[key](array)


def _check_picture(name: str, image: np.ndarray) -> None:
    """Reject anything that is not an (H, W, 3) uint8 picture, before pillow misreads it."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{name}: expected (H, W, 3) uint8, got {image.shape} {image.dtype}")


def _cell(key: str, image: np.ndarray, cell: int) -> np.ndarray:
    """Fit the picture into a cell x cell square (aspect kept by padding), key on top."""
    height, width, _ = image.shape
    scale = min(cell / width, cell / height)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    # Nearest keeps taxel blocks and dots crisp when enlarging; Lanczos avoids aliasing
    # when shrinking.
    resample = Image.Resampling.NEAREST if scale >= 1 else Image.Resampling.LANCZOS
    fitted = np.asarray(Image.fromarray(image).resize(size, resample))
    label = Image.new("RGB", (cell, _TEXT_PX + 8), (0, 0, 0))
    ImageDraw.Draw(label).text((4, 3), key, fill=(255, 255, 255), font=_FONT)
    return np.concatenate([np.asarray(label), _pad(fitted, cell, cell, fill=40)], axis=0)


def contact_sheet(images: dict[str, np.ndarray], columns: int = 3, *,
                  cell: int = 320) -> np.ndarray:
    """Tile the pictures (each labelled with its key) into one (H, W, 3) uint8 sheet.

    Cells share one square size so the grid stays regular whatever each picture's shape;
    320 holds a tactile frame unscaled. Unused cells of the last row stay dark.
    """
    if not images:
        raise ValueError("contact sheet needs at least one picture")
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    cells = []
    for key, image in images.items():
        image = np.asarray(image)
        _check_picture(key, image)
        cells.append(_cell(key, image, cell))
    blank = np.full_like(cells[0], 40)
    cells += [blank] * (-len(cells) % columns)
    rows = [np.concatenate(cells[i:i + columns], axis=1) for i in range(0, len(cells), columns)]
    return np.concatenate(rows, axis=0)


def save_png(image: np.ndarray, path: pathlib.Path) -> None:
    """Write the picture as PNG (lossless, so scales stay exact), creating parent folders."""
    image = np.asarray(image)
    _check_picture(str(path), image)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="PNG")
