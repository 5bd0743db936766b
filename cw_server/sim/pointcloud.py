"""Front RGB-D back-projected to the world frame, cropped and farthest-point sampled.

Farthest-point sampling (open3d) keeps thin structures such as the plug tip that uniform
subsampling would drop; it runs on a fixed-stride subset first because its cost grows
with points x samples.

Only what the crop keeps needs rendering: `scenery_outside` names the static bodies that
can neither show inside the crop nor hide any point of it from the camera (the table, the
room, a backdrop wall), `links_outside` the robot links that are where they cannot either
(the base and upper arm, mostly), and the point-cloud render leaves them out
(`cameras.render`, `hidden`). The table alone fills about two thirds of the frame, and
TinyRenderer's cost is pixel fill. The crop's pixels, their depth and colour, and so the
cloud, are bit for bit those of the full render (tests/sim/test_observation_pins.py).

A smaller render of just the crop's part of the frame (an off-centre projection) is not
an option: it gives the same colours but depth values that differ in the last bit at a
few hundred pixels (measured for issue 21: 181 of 18432 in one half-frame), and the cloud
with them.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d
from pybullet_utils.bullet_client import BulletClient

from cw_client.shared.modalities import POINTCLOUD_SIZE
from cw_server.sim.cameras import CameraImage, CameraSpec, HiddenLink


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned crop box in the world frame (metres); a task's view sets it (`sim.view`)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= self.low) & (points <= self.high), axis=1)


FPS_CANDIDATES = 4096
SCENERY_MARGIN = 0.001  # m between a left-out body and the box around the eye and the crop


@lru_cache(maxsize=8)
def _pixel_ndc(spec: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """Normalised device x and y of every pixel centre, flat (H*W,): fixed per camera."""
    rows, cols = np.mgrid[0 : spec.height, 0 : spec.width]
    ndc_x = (2.0 * (cols + 0.5) / spec.width - 1.0).ravel()
    ndc_y = (1.0 - 2.0 * (rows + 0.5) / spec.height).ravel()
    ndc_x.flags.writeable = ndc_y.flags.writeable = False
    return ndc_x, ndc_y


def back_project(image: CameraImage, spec: CameraSpec) -> np.ndarray:
    """World-frame XYZ of every pixel, (H*W, 3), from a linear depth image."""
    assert image.depth is not None
    ndc_x, ndc_y = _pixel_ndc(spec)
    depth = image.depth.ravel().astype(np.float64)
    tan_half = np.tan(np.deg2rad(spec.fov_deg) / 2.0)
    aspect = spec.width / spec.height
    # Row by row, the products in the order (ndc * depth) * tan_half (* aspect): the same
    # rounding as one expression per row, without its temporaries.
    camera = np.empty((4, depth.size))
    np.multiply(ndc_x, depth, out=camera[0])
    camera[0] *= tan_half
    camera[0] *= aspect
    np.multiply(ndc_y, depth, out=camera[1])
    camera[1] *= tan_half
    np.negative(depth, out=camera[2])
    camera[3] = 1.0
    view = image.view.reshape(4, 4).T  # PyBullet matrices are column-major
    world = np.linalg.inv(view) @ camera
    return world[:3].T


def sample_pixels(image: CameraImage, spec: CameraSpec, workspace: Workspace) -> np.ndarray:
    """Flat pixel indices of the 1024 points: the pixels inside the workspace, a fixed-stride
    subset of them, farthest-point sampled (start index 0); repeated cyclically if fewer
    than 1024 survive, empty if none does. Deterministic."""
    return _sample(back_project(image, spec), image, spec, workspace)


def _sample(xyz: np.ndarray, image: CameraImage, spec: CameraSpec, workspace: Workspace) -> np.ndarray:
    keep = workspace.contains(xyz) & (image.depth.ravel() < spec.far * 0.999)
    pixels = np.flatnonzero(keep)
    if len(pixels) == 0:
        return pixels
    pixels = pixels[::max(1, int(np.ceil(len(pixels) / FPS_CANDIDATES)))]
    if len(pixels) <= POINTCLOUD_SIZE:
        return pixels[np.arange(POINTCLOUD_SIZE) % len(pixels)]
    return pixels[_farthest_points(np.ascontiguousarray(xyz[pixels]))]


def _farthest_points(candidates: np.ndarray) -> np.ndarray:
    """Rows of `candidates` that open3d's farthest-point sampling picks (start index 0), in
    its order. Each point carries its row number as its colour, which the sampling copies
    along, so no search is needed; where two rows are the same point (never seen: they are
    different pixels) the row search of benchmark v4 picks which one, as it always did."""
    cloud = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(candidates))
    rows = np.zeros_like(candidates)
    rows[:, 0] = np.arange(len(candidates))
    cloud.colors = open3d.utility.Vector3dVector(rows)
    sampled = cloud.farthest_point_down_sample(POINTCLOUD_SIZE, 0)
    x = np.sort(candidates[:, 0])
    if np.any(x[1:] == x[:-1]):  # rows may repeat: look the picked points up as before
        return _row_positions(candidates, np.asarray(sampled.points))
    return np.asarray(sampled.colors)[:, 0].astype(np.intp)


def _row_positions(rows: np.ndarray, picked: np.ndarray) -> np.ndarray:
    """Where each row of `picked` (exact copies of rows of `rows`) sits in `rows`."""
    void = np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))
    keys, wanted = rows.view(void).ravel(), np.ascontiguousarray(picked, dtype=rows.dtype).view(void).ravel()
    order = np.argsort(keys)
    return order[np.searchsorted(keys[order], wanted)]


def sample_pointcloud(image: CameraImage, spec: CameraSpec, workspace: Workspace) -> np.ndarray:
    """(1024, 6) float32 XYZRGB of the `sample_pixels` points (zeros if the crop is empty)."""
    xyz = back_project(image, spec)
    pixels = _sample(xyz, image, spec, workspace)
    if len(pixels) == 0:
        return np.zeros((POINTCLOUD_SIZE, 6), dtype=np.float32)
    rgb = image.rgb.reshape(-1, 3)[pixels].astype(np.float64) / 255.0
    return np.concatenate([xyz[pixels], rgb], axis=1).astype(np.float32)


def _region(eye: tuple[float, float, float], workspace: Workspace) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned box around the eye and the crop, widened by SCENERY_MARGIN: every
    line of sight to a point in the crop lies in it."""
    corners = np.array([eye, workspace.low, workspace.high])
    return corners.min(axis=0) - SCENERY_MARGIN, corners.max(axis=0) + SCENERY_MARGIN


def _outside(low: np.ndarray, high: np.ndarray, region: tuple[np.ndarray, np.ndarray]) -> bool:
    return bool(np.any(high < region[0]) or np.any(low > region[1]))


def scenery_outside(client: BulletClient, bodies: Iterable[int], eye: tuple[float, float, float],
                    workspace: Workspace) -> tuple[HiddenLink, ...]:
    """The bodies among `bodies` that a render from `eye` may leave out without changing a
    pixel the crop keeps: static (mass 0), linkless, drawn only with boxes of one colour,
    every box wholly outside the box around the eye and the crop (`_region`). Such a body
    neither shows in the crop nor hides any of it; the pixels it covered were not kept and
    stay so (behind it lies nothing of the crop either).

    Call it with bodies that stay where they are built: their poses are read once.
    """
    region = _region(eye, workspace)
    hidden = []
    for body in bodies:
        shapes = client.getVisualShapeData(body)
        dynamics = client.getDynamicsInfo(body, -1)
        if (not shapes or client.getNumJoints(body) != 0 or dynamics[0] != 0.0 or any(dynamics[3])
                or tuple(dynamics[4]) != (0.0, 0.0, 0.0, 1.0)
                or len({shape[7] for shape in shapes}) != 1
                or any(shape[1] != -1 or shape[2] != client.GEOM_BOX for shape in shapes)):
            continue
        position, orientation = client.getBasePositionAndOrientation(body)
        base = np.array(client.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        outside = True
        for shape in shapes:
            rotation = base @ np.array(client.getMatrixFromQuaternion(shape[6])).reshape(3, 3)
            centre = np.asarray(position) + base @ np.asarray(shape[5])
            half = np.abs(rotation) @ (np.asarray(shape[3]) / 2.0)
            outside &= _outside(centre - half, centre + half, region)
        if outside:
            hidden.append(HiddenLink(body, -1, tuple(float(v) for v in shapes[0][7])))
    return tuple(hidden)


def drawn_as_collided(client: BulletClient, body: int) -> tuple[HiddenLink, ...]:
    """The links of `body` whose one visual shape is its one collision shape (same mesh file
    or box, scale and pose), with their colours: a link's collision AABB (`getAABB`, which
    adds Bullet's margins) then bounds what the renderer draws of it. The Panda's links
    are drawn with their collision meshes."""
    links = []
    for link in range(-1, client.getNumJoints(body)):
        visual = [shape for shape in client.getVisualShapeData(body) if shape[1] == link]
        collision = client.getCollisionShapeData(body, link)
        if len(visual) != 1 or len(collision) != 1:
            continue
        (v,), (c,) = visual, collision
        dynamics = client.getDynamicsInfo(body, link)
        # Collision frames are given from the link's inertial frame, visual ones from the link frame.
        position, orientation = client.multiplyTransforms(dynamics[3], dynamics[4], c[5], c[6])
        if (v[2] != c[2] or v[4] != c[4] or not np.allclose(v[3], c[3], rtol=0.0, atol=1e-12)
                or not np.allclose(position, v[5], rtol=0.0, atol=1e-12)
                or not np.allclose(np.abs(np.dot(orientation, v[6])), 1.0, rtol=0.0, atol=1e-12)):
            continue
        links.append(HiddenLink(body, link, tuple(float(x) for x in v[7])))
    return tuple(links)


def links_outside(client: BulletClient, links: Iterable[HiddenLink], eye: tuple[float, float, float],
                  workspace: Workspace) -> tuple[HiddenLink, ...]:
    """Those of `links` (from `drawn_as_collided`) whose collision AABB, where they are now,
    lies wholly outside the box around the eye and the crop: as `scenery_outside`, for
    links that move."""
    region = _region(eye, workspace)
    return tuple(link for link in links if _outside(*map(np.asarray, client.getAABB(link.body, link.link)), region))
