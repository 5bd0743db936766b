"""GelSight-R1.5-like shading of a gel indentation map, after Taxim's polynomial table.

Taxim (Si and Yuan, RA-L 2022, github.com/CMURoboTouch/Taxim) calibrates a real GelSight
R1.5 by pressing a ball into it. The result is a table indexed by the surface normal
(gradient magnitude bin x gradient direction bin). Each entry holds, per colour channel, a
quadratic polynomial in pixel position, `[x^2, y^2, xy, x, y, 1]`. It gives the intensity
*change* from the flat-gel frame: Taxim adds its recorded background to the table output
(`sim_img_r + self.real_bg` in its render code).

Taxim's recipe, which this module follows: gel height in pixels, 5x5 blur, central-difference
gradients, `mag = atan(|grad|)` and `dir = atan2(dz/dx, dz/dy)`, bins of width
`(pi/2) / (bins - 1)` and `2 pi / (bins - 1)` starting at 0 and -pi, then the per-pixel
polynomial. There are three differences:

* Each direction is referenced to its own zero-slope entry. The calibration has few samples
  near zero slope, and the shipped table's lowest magnitude bins repeat direction-dependent
  values up to about 25 intensity levels apart. Subtracting `table[0, dir]` makes the
  response continuous at zero slope. So a flat gel is exactly the background, and the rim of
  a contact has no halo.
* The table was fitted on a 320x240 (wide x high) image. A portrait sensor image is mapped
  onto that frame by a 90 degree rotation, not a mirror, so the lighting stays physically
  consistent. Other sizes are scaled onto it.
* No background image ships with the table, so the flat-gel frame is synthesised. It is the
  table's own zero-slope prediction plus a smooth, slightly bluish grey with mild
  vignetting, as in real GelSight frames.
"""
from __future__ import annotations

import pathlib

import numpy as np

from cw_server.paths import TAXIM_TABLE, require

# Taxim's GelSight R1.5 image is psp.w x psp.h = 320 x 240; the table's x runs along the
# 320 columns and y along the 240 rows (np.meshgrid(range(psp.w), range(psp.h))).
_CALIB_W, _CALIB_H = 320, 240

# cv2.GaussianBlur(h, (5, 5), 0), as used by Taxim, uses OpenCV's fixed binomial kernel for
# ksize 5 and sigma 0.
_BLUR = np.array([1.0, 4.0, 6.0, 4.0, 1.0], dtype=np.float32) / 16.0
_BLUR_RADIUS = 2
# A nonzero input pixel changes the output up to this far away: blur reach plus one for the
# central difference.
_REACH = _BLUR_RADIUS + 1

# Flat-gel tint before the table's zero-slope term. Mid-range values keep the table's
# +-100 level shading away from clipping. The corners are 15 % darker.
_BASE_RGB = np.array([150.0, 156.0, 166.0])
_VIGNETTE = 0.15


class GelOptics:
    """Render gel indentation maps of one sensor size as GelSight-like RGB images.

    Everything independent of the input is precomputed: the polynomial basis in the
    calibration frame, the table referenced to zero slope, and the background. Only the
    bounding box of the contact plus `_REACH` pixels is shaded; the rest is the background.
    """

    def __init__(self, shape: tuple[int, int] = (320, 240), mm_per_pixel: float = 0.0625,
                 table_path: pathlib.Path | None = None) -> None:
        """`shape` is (rows, cols) of the gel camera image; `mm_per_pixel` its resolution."""
        rows, cols = (int(n) for n in shape)
        if rows < 2 or cols < 2:
            raise ValueError(f"shape must be at least 2x2, got {shape}")
        if not mm_per_pixel > 0.0:
            raise ValueError(f"mm_per_pixel must be positive, got {mm_per_pixel}")
        self._shape = (rows, cols)
        self._pixels_per_m = np.float32(1000.0 / mm_per_pixel)
        # Portrait images are the calibration frame turned a quarter turn clockwise.
        self._portrait = rows > cols

        with np.load(table_path or require(TAXIM_TABLE)) as data:
            bins = int(data["bins"])
            table = np.stack([data["grad_r"], data["grad_g"], data["grad_b"]])  # (3, m, d, 6)
        if table.shape != (3, bins, bins, 6):
            raise ValueError(f"unexpected shading table shape {table.shape[1:]}")
        self._bins = bins
        # Taxim: x_binr = 0.5 pi / (bins - 1) over [0, pi/2], y_binr = 2 pi / (bins - 1) over
        # [-pi, pi]. The products below never reach `bins`, even at the float32 ends of the
        # ranges, so the indices need no clipping.
        self._mag_scale = np.float32((bins - 1) / (0.5 * np.pi))
        self._dir_scale = np.float32((bins - 1) / (2.0 * np.pi))

        delta = table - table[:, :1]  # each direction relative to its zero-slope entry
        # (channel, coefficient) rows, one column per flat bin index: a pixel's 18
        # coefficients are one column gather from contiguous rows.
        self._delta = np.ascontiguousarray(
            delta.transpose(0, 3, 1, 2).reshape(18, bins * bins), dtype=np.float32)

        x, y = self._calibration_coordinates()
        basis = np.stack([x * x, y * y, x * y, x, y, np.ones_like(x)])  # (6, rows, cols)
        self._basis = basis.astype(np.float32)

        # A flat pixel has magnitude bin 0 and the direction bin of atan2(0, 0) = 0.
        flat_entry = table[:, 0, int(np.float32(np.pi) * self._dir_scale)]  # (3, 6)
        flat_shading = np.einsum("kij,ck->ijc", basis, flat_entry)
        # The 0.5 offset makes the float -> uint8 truncation in render() a rounding.
        self._level = (_flat_gel_tint(self._shape) + flat_shading + 0.5).astype(np.float32)
        self._background = np.clip(self._level, 0.0, 255.0).astype(np.uint8)

    @property
    def background(self) -> np.ndarray:
        """The flat-gel image, (rows, cols, 3) uint8; a fresh copy, so callers may edit it."""
        return self._background.copy()

    def render(self, indentation_m: np.ndarray) -> np.ndarray:
        """Shade an indentation map (metres, >= 0, 0 where nothing touches) into RGB uint8.

        The indentation pushes the gel surface towards the camera, so it is a positive
        height, as in Taxim's height maps.
        """
        depth = np.asarray(indentation_m)
        if depth.shape != self._shape:
            raise ValueError(f"indentation shape {depth.shape} != sensor shape {self._shape}")
        # NaN and inf are nonzero, so they fall in the bounding box checked below.
        touched_rows = np.flatnonzero(depth.any(axis=1))
        if touched_rows.size == 0:
            return self._background.copy()
        r_lo, r_hi = int(touched_rows[0]), int(touched_rows[-1]) + 1
        touched_cols = np.flatnonzero(depth[r_lo:r_hi].any(axis=0))
        c_lo, c_hi = int(touched_cols[0]), int(touched_cols[-1]) + 1
        if not np.isfinite(depth[r_lo:r_hi, c_lo:c_hi]).all():
            raise ValueError("indentation contains NaN or inf")

        rows, cols = self._shape
        o_r0, o_r1 = max(r_lo - _REACH, 0), min(r_hi + _REACH, rows)
        o_c0, o_c1 = max(c_lo - _REACH, 0), min(c_hi + _REACH, cols)
        out = self._background.copy()
        out[o_r0:o_r1, o_c0:o_c1] = self._shade(depth, o_r0, o_r1, o_c0, o_c1)
        return out

    def _shade(self, depth: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Shaded uint8 pixels of the window [r0:r1, c0:c1]."""
        rows, cols = self._shape
        # Blurred heights are needed one pixel beyond the window for the central differences.
        pad = _BLUR_RADIUS + 1
        i_r0, i_r1 = max(r0 - pad, 0), min(r1 + pad, rows)
        i_c0, i_c1 = max(c0 - pad, 0), min(c1 + pad, cols)
        height = depth[i_r0:i_r1, i_c0:i_c1].astype(np.float32) * self._pixels_per_m
        # Beyond the image border, the gel is assumed to continue the border pixels.
        height = np.pad(height, ((i_r0 - (r0 - pad), (r1 + pad) - i_r1),
                                 (i_c0 - (c0 - pad), (c1 + pad) - i_c1)), mode="edge")

        blur = _blur5x5(height)

        # Taxim's dz/dx runs down its image rows and dz/dy along its columns. A portrait image
        # is the calibration frame turned clockwise: calibration rows run right to left,
        # calibration columns run down.
        if self._portrait:
            dzdx = 0.5 * (blur[1:-1, :-2] - blur[1:-1, 2:])
            dzdy = 0.5 * (blur[2:, 1:-1] - blur[:-2, 1:-1])
        else:
            dzdx = 0.5 * (blur[2:, 1:-1] - blur[:-2, 1:-1])
            dzdy = 0.5 * (blur[1:-1, 2:] - blur[1:-1, :-2])

        mag = np.arctan(np.sqrt(dzdx * dzdx + dzdy * dzdy))
        direction = np.arctan2(dzdx, dzdy)  # 0 where the gel is flat, as in Taxim
        mag *= self._mag_scale
        direction += np.float32(np.pi)
        direction *= self._dir_scale
        # Non-negative, so truncation is Taxim's floor.
        index = mag.astype(np.intp) * self._bins + direction.astype(np.intp)

        n_rows, n_cols = r1 - r0, c1 - c0
        coef = np.take(self._delta, index.ravel(), axis=1).reshape(3, 6, n_rows, n_cols)
        coef *= self._basis[:, r0:r1, c0:c1]
        shading = coef.sum(axis=1)  # (3, n_rows, n_cols)

        pixels = self._level[r0:r1, c0:c1] + shading.transpose(1, 2, 0)
        np.clip(pixels, 0.0, 255.0, out=pixels)
        return pixels.astype(np.uint8)

    def _calibration_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """Taxim pixel coordinates (x along its 320 columns, y along its 240 rows) per pixel."""
        rows, cols = self._shape
        r, c = np.meshgrid(np.arange(rows, dtype=np.float64),
                           np.arange(cols, dtype=np.float64), indexing="ij")
        if self._portrait:
            # Clockwise quarter turn: calibration column = image row, and calibration row
            # counts from the right edge of the image.
            x = r * ((_CALIB_W - 1) / (rows - 1))
            y = (cols - 1 - c) * ((_CALIB_H - 1) / (cols - 1))
        else:
            x = c * ((_CALIB_W - 1) / (cols - 1))
            y = r * ((_CALIB_H - 1) / (rows - 1))
        return x, y


def _blur5x5(a: np.ndarray) -> np.ndarray:
    """Separable 5x5 blur of `a`, without padding: the result is 4 smaller on each axis."""
    k = _BLUR
    a = k[0] * (a[:, :-4] + a[:, 4:]) + k[1] * (a[:, 1:-3] + a[:, 3:-1]) + k[2] * a[:, 2:-2]
    return k[0] * (a[:-4] + a[4:]) + k[1] * (a[1:-3] + a[3:-1]) + k[2] * a[2:-2]


def _flat_gel_tint(shape: tuple[int, int]) -> np.ndarray:
    """Smooth GelSight-like grey with a blue cast, darker towards the corners: (rows, cols, 3)."""
    rows, cols = shape
    u = np.linspace(-1.0, 1.0, rows)[:, None]
    v = np.linspace(-1.0, 1.0, cols)[None, :]
    falloff = 1.0 - _VIGNETTE * (u * u + v * v) / 2.0
    return falloff[:, :, None] * _BASE_RGB
