"""Front RGB-D back-projected to the world frame, cropped and farthest-point sampled.

Farthest-point sampling (open3d) keeps thin structures such as the plug tip that uniform
subsampling would drop; it runs on a fixed-stride subset first because its cost grows
with points x samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d

from cw_client.shared.modalities import POINTCLOUD_SIZE
from cw_server.sim.cameras import CameraImage, CameraSpec


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned crop box in the world frame (metres); a task's view sets it (`sim.view`)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= self.low) & (points <= self.high), axis=1)


FPS_CANDIDATES = 4096


def back_project(image: CameraImage, spec: CameraSpec) -> np.ndarray:
    """World-frame XYZ of every pixel, (H*W, 3), from a linear depth image."""
    assert image.depth is not None
    rows, cols = np.mgrid[0 : spec.height, 0 : spec.width]
    ndc_x = (2.0 * (cols + 0.5) / spec.width - 1.0).ravel()
    ndc_y = (1.0 - 2.0 * (rows + 0.5) / spec.height).ravel()
    depth = image.depth.ravel().astype(np.float64)
    tan_half = np.tan(np.deg2rad(spec.fov_deg) / 2.0)
    aspect = spec.width / spec.height
    camera = np.stack([ndc_x * depth * tan_half * aspect, ndc_y * depth * tan_half, -depth, np.ones_like(depth)])
    view = image.view.reshape(4, 4).T  # PyBullet matrices are column-major
    world = np.linalg.inv(view) @ camera
    return world[:3].T


def sample_pixels(image: CameraImage, spec: CameraSpec, workspace: Workspace) -> np.ndarray:
    """Flat pixel indices of the 1024 points: the pixels inside the workspace, a fixed-stride
    subset of them, farthest-point sampled (start index 0); repeated cyclically if fewer
    than 1024 survive, empty if none does. Deterministic."""
    xyz = back_project(image, spec)
    keep = workspace.contains(xyz) & (image.depth.ravel() < spec.far * 0.999)
    pixels = np.flatnonzero(keep)
    if len(pixels) == 0:
        return pixels
    pixels = pixels[::max(1, int(np.ceil(len(pixels) / FPS_CANDIDATES)))]
    if len(pixels) <= POINTCLOUD_SIZE:
        return pixels[np.arange(POINTCLOUD_SIZE) % len(pixels)]
    candidates = np.ascontiguousarray(xyz[pixels])
    sampled = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(candidates)).farthest_point_down_sample(
        POINTCLOUD_SIZE, 0)
    return pixels[_row_positions(candidates, np.asarray(sampled.points))]


def _row_positions(rows: np.ndarray, picked: np.ndarray) -> np.ndarray:
    """Where each row of `picked` (exact copies of rows of `rows`) sits in `rows`."""
    void = np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))
    keys, wanted = rows.view(void).ravel(), np.ascontiguousarray(picked, dtype=rows.dtype).view(void).ravel()
    order = np.argsort(keys)
    return order[np.searchsorted(keys[order], wanted)]


def sample_pointcloud(image: CameraImage, spec: CameraSpec, workspace: Workspace) -> np.ndarray:
    """(1024, 6) float32 XYZRGB of the `sample_pixels` points (zeros if the crop is empty)."""
    pixels = sample_pixels(image, spec, workspace)
    if len(pixels) == 0:
        return np.zeros((POINTCLOUD_SIZE, 6), dtype=np.float32)
    xyz = back_project(image, spec)[pixels]
    rgb = image.rgb.reshape(-1, 3)[pixels].astype(np.float64) / 255.0
    return np.concatenate([xyz, rgb], axis=1).astype(np.float32)
