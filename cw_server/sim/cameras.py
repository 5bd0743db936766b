"""Pinhole cameras rendered with PyBullet's TinyRenderer (CPU, headless, deterministic).

A camera is a frozen spec (resolution, field of view, clipping planes) plus a pose: fixed
in the world for the front view (where the task's view puts it, `sim.view`), attached to the hand for the wrist
view. OpenGL-based renderers are avoided on purpose: they need a display or EGL and are no faster in
software (benchmarks/RESULTS.md).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient


@dataclass(frozen=True)
class CameraSpec:
    width: int = 256
    height: int = 256
    fov_deg: float = 45.0
    near: float = 0.02
    far: float = 2.0

    def projection_matrix(self, client: BulletClient) -> list[float]:
        return client.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, self.near, self.far)

    def linearise_depth(self, depth_buffer: np.ndarray) -> np.ndarray:
        """Metric distance along the optical axis from TinyRenderer's [0, 1] depth buffer."""
        return self.far * self.near / (self.far - (self.far - self.near) * depth_buffer)


@dataclass(frozen=True)
class CameraPose:
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]


@dataclass
class CameraImage:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray | None  # (H, W) float32 metres along the optical axis, when asked for
    view: np.ndarray  # 4x4 column-major view matrix as PyBullet returns it
    projection: np.ndarray
    # (H, W) int32 body id + ((link index + 1) << 24) of each pixel, -1 for none, when asked
    # for: says which body a pixel (and so a point-cloud point) shows (`sim.framing`).
    segmentation: np.ndarray | None = None


# TinyRenderer's own defaults. It scales only the diffuse term by `lightColor`, so a dim
# scene also scales the ambient term by the light's mean intensity; at white light this is
# bit-identical to the default call.
AMBIENT, DIFFUSE = 0.6, 0.35


@dataclass(frozen=True)
class HiddenLink:
    """A link (-1: the base) left out of a render, and the one colour all its visual shapes
    have (put back after the render)."""

    body: int
    link: int
    rgba: tuple[float, float, float, float]


def render(client: BulletClient, spec: CameraSpec, pose: CameraPose, with_depth: bool,
           light_color: tuple[float, float, float] = (1.0, 1.0, 1.0), with_segmentation: bool = False,
           hidden: Sequence[HiddenLink] = ()) -> CameraImage:
    """Render one frame; depth is linearised and the segmentation mask made only when requested.

    `hidden` links are left out of this frame only: TinyRenderer skips a shape whose alpha
    is 0 before rasterising it (pixel fill is most of a render's cost), and every other
    triangle's pixels come out as they would with the link drawn, except where the link
    itself is the nearest surface. Their colours are put back before this returns.
    """
    view = client.computeViewMatrix(pose.eye, pose.target, pose.up)
    projection = spec.projection_matrix(client)
    flags = client.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if with_segmentation else client.ER_NO_SEGMENTATION_MASK
    for item in hidden:
        client.changeVisualShape(item.body, item.link, rgbaColor=[*item.rgba[:3], 0.0])
    try:
        _, _, rgba, depth, segmentation = client.getCameraImage(
            spec.width, spec.height, viewMatrix=view, projectionMatrix=projection,
            renderer=client.ER_TINY_RENDERER, flags=flags,
            lightDirection=[0.4, -0.3, 1.0], lightColor=list(light_color), shadow=0,
            lightAmbientCoeff=AMBIENT * float(np.mean(light_color)), lightDiffuseCoeff=DIFFUSE,
        )
    finally:
        for item in hidden:
            client.changeVisualShape(item.body, item.link, rgbaColor=list(item.rgba))
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(spec.height, spec.width, 4)
    linear = None
    if with_depth:
        buffer = np.asarray(depth, dtype=np.float32).reshape(spec.height, spec.width)
        linear = spec.linearise_depth(buffer).astype(np.float32)
    mask = np.asarray(segmentation, dtype=np.int32).reshape(spec.height, spec.width) if with_segmentation else None
    return CameraImage(rgb=np.ascontiguousarray(rgba[..., :3]), depth=linear,
                       view=np.asarray(view), projection=np.asarray(projection), segmentation=mask)


def wrist_pose(hand_position: np.ndarray, hand_rotation: np.ndarray) -> CameraPose:
    """A camera on the hand, 6 cm off-axis, looking past the fingertips.

    `hand_rotation` is the hand's 3x3 rotation matrix; its z axis points along the fingers.
    """
    x_axis, z_axis = hand_rotation[:, 0], hand_rotation[:, 2]
    eye = hand_position + 0.06 * x_axis + 0.03 * z_axis
    target = hand_position + 0.16 * z_axis
    return CameraPose(eye=tuple(eye), target=tuple(target), up=tuple(x_axis))
