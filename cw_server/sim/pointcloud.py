"""Front RGB-D back-projected to the world frame, cropped and farthest-point sampled.

Farthest-point sampling (open3d) keeps thin structures such as the plug tip that uniform
subsampling would drop; it runs on a fixed-stride subset first because its cost grows
with points x samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d

from cw_client.modalities import POINTCLOUD_SIZE
from cw_server.sim.cameras import CameraImage, CameraSpec


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned crop box in the world frame (metres); z starts above the table top."""

    low: tuple[float, float, float] = (0.25, -0.35, 0.003)
    high: tuple[float, float, float] = (0.85, 0.35, 0.45)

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


def sample_pointcloud(image: CameraImage, spec: CameraSpec, workspace: Workspace) -> np.ndarray:
    """(1024, 6) float32 XYZRGB: cropped to the workspace and farthest-point sampled.

    Deterministic: the candidate subset uses a fixed stride and FPS starts at index 0. If
    fewer than 1024 points survive the crop, points are repeated cyclically.
    """
    xyz = back_project(image, spec)
    rgb = image.rgb.reshape(-1, 3).astype(np.float64) / 255.0
    keep = workspace.contains(xyz) & (image.depth.ravel() < spec.far * 0.999)
    xyz, rgb = xyz[keep], rgb[keep]
    if len(xyz) == 0:
        return np.zeros((POINTCLOUD_SIZE, 6), dtype=np.float32)
    stride = max(1, int(np.ceil(len(xyz) / FPS_CANDIDATES)))
    xyz, rgb = xyz[::stride], rgb[::stride]
    if len(xyz) > POINTCLOUD_SIZE:
        cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(xyz))
        cloud.colors = open3d.utility.Vector3dVector(rgb)
        sampled = cloud.farthest_point_down_sample(POINTCLOUD_SIZE, 0)
        xyz, rgb = np.asarray(sampled.points), np.asarray(sampled.colors)
    else:
        index = np.arange(POINTCLOUD_SIZE) % len(xyz)
        xyz, rgb = xyz[index], rgb[index]
    return np.concatenate([xyz, rgb], axis=1).astype(np.float32)
