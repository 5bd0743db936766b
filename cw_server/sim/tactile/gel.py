"""Gel pad geometry and exact ray casting against box primitives.

The tactile depth is found by casting one ray per gel pixel (or per taxel) from just behind
the sensing surface, along the camera axis, against the box primitives near the pad. All
task geometry is built from boxes (see `cw_server.sim.shapes`), so the slab test is exact,
needs no render scene, and costs only the pixels under each box's footprint.

Frames: the gel camera link (URDF `panda_*finger_gelcam`) has z pointing through the gel
towards the object; image columns run along its x axis, rows along its y axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pybullet_utils.bullet_client import BulletClient

from cw_client.shared.modalities import FORCE_FIELD_SHAPE, TACTILE_IMAGE_SHAPE
from cw_server.sim.frames import frame_pose, rotation_matrix


@dataclass(frozen=True)
class GelSpec:
    """A GelSight-R1.5-like pad: 20 x 15 mm sensing area, 320 x 240 pixels, 10 x 14 taxels."""

    image_shape: tuple[int, int] = TACTILE_IMAGE_SHAPE
    taxel_shape: tuple[int, int] = FORCE_FIELD_SHAPE
    pixel_pitch: float = 0.0000625  # m; 320 px x 0.0625 mm = 20 mm
    surface_distance: float = 0.020  # m from the gel camera to the sensing surface
    ray_backoff: float = 0.003  # rays start this far behind the surface, inside the pad
    max_indentation: float = 0.003  # m; deeper readings saturate (the gel is 4 mm thick)
    # TACTO's shortcut for a soft gel on rigid bodies: a contact pressing with normal force
    # F indents the gel by min(F, push_max_force) / push_max_force * push_max_depth.
    push_max_force: float = 100.0  # N (TACTO's default)
    push_max_depth: float = 0.002  # m

    @property
    def extent(self) -> tuple[float, float]:
        """(rows, cols) size of the sensing area in metres."""
        return self.image_shape[0] * self.pixel_pitch, self.image_shape[1] * self.pixel_pitch

    def grid(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre (x, y) coordinates in the camera frame of a rows x cols grid on the area."""
        height, width = self.extent
        ys = (np.arange(shape[0]) + 0.5) * (height / shape[0]) - height / 2.0
        xs = (np.arange(shape[1]) + 0.5) * (width / shape[1]) - width / 2.0
        return xs, ys

    def push_depth(self, normal_force: float) -> float:
        return min(max(normal_force, 0.0), self.push_max_force) / self.push_max_force * self.push_max_depth


@dataclass(frozen=True)
class BoxShape:
    """One box collision shape in the world frame, with the link it belongs to."""

    body: int
    link: int
    center: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3) box axes as columns
    half_extents: np.ndarray  # (3,)

    def corners(self) -> np.ndarray:
        return self.center + (_CORNER_SIGNS * self.half_extents) @ self.rotation.T


_CORNER_SIGNS = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # (8, 3)


def box_shapes(client: BulletClient, body: int, link: int) -> list[BoxShape]:
    """The box collision shapes of one link; other shape types carry no tactile signal."""
    shapes = []
    pose = frame_pose(client, body, link)
    position, rotation = pose[:3], rotation_matrix(pose)
    for shape in client.getCollisionShapeData(body, link):
        if shape[2] != client.GEOM_BOX:
            continue
        local_rotation = np.array(client.getMatrixFromQuaternion(shape[6])).reshape(3, 3)
        shapes.append(BoxShape(
            body=body, link=link, center=position + rotation @ np.array(shape[5]),
            rotation=rotation @ local_rotation, half_extents=np.array(shape[3]) / 2.0,
        ))
    return shapes


@dataclass
class RayHits:
    """Per grid cell: signed distance from the sensing surface to the first box (m, +inf
    where nothing is hit; negative where a box reaches into the gel), the index of the box
    hit (-1 for none) and, when asked for, the entered face's world normal."""

    distance: np.ndarray
    shape_index: np.ndarray
    normal: np.ndarray | None


def cast_rays(
    xs: np.ndarray, ys: np.ndarray, camera_position: np.ndarray, camera_rotation: np.ndarray,
    shapes: list[BoxShape], spec: GelSpec, with_normals: bool, reach: float = np.inf,
) -> RayHits:
    """Cast rays along the camera z axis from every (x, y) grid cell against `shapes`.

    All rays share one direction and their origins form a regular grid, so each slab
    parameter is an affine function of the cell's (x, y): it is evaluated on 2-D arrays,
    one box axis at a time, only over the pixels under the box's footprint. Boxes lying
    wholly farther than `reach` beyond the sensing surface, or wholly behind the rays'
    start, are skipped: they cannot indent the gel (in a grasp this drops the opposite
    finger and the parts behind the object).

    Without normals (the depth image) a box is also skipped when it misses the slab of
    space the rays cross up to `reach` (tested in the box's own frame: the room's floor and
    walls, which a pad's neighbourhood query returns whole), so distances of `reach` or
    more may read +inf there: the indentation, `reach - distance` clipped at 0, is the
    same. With normals every box that any ray hits is kept, at any distance: the force
    field reads which box each taxel's ray meets even where nothing presses.
    """
    shape = (len(ys), len(xs))
    distance = np.full(shape, np.inf)
    index = np.full(shape, -1, dtype=np.int64)
    normal = np.zeros(shape + (3,)) if with_normals else None
    start_z = spec.surface_distance - spec.ray_backoff
    slab = _ray_slab(xs, ys, start_z, spec.surface_distance + reach) if not with_normals else None
    for k, box in enumerate(shapes):
        corners = (box.corners() - camera_position) @ camera_rotation  # in the camera frame
        if corners[:, 2].min() - spec.surface_distance > reach or corners[:, 2].max() < start_z - _BEHIND:
            continue
        cols = _index_range(xs, corners[:, 0].min(), corners[:, 0].max())
        rows = _index_range(ys, corners[:, 1].min(), corners[:, 1].max())
        if cols is None or rows is None:
            continue
        center = camera_rotation.T @ (box.center - camera_position)
        axes = camera_rotation.T @ box.rotation  # box axes (columns) in the camera frame
        if slab is not None and _misses(slab, center, axes, box.half_extents):
            continue
        gx, gy = xs[cols][None, :], ys[rows][:, None]
        window = (rows, cols)
        if normal is None:
            _nearest_entry(gx, gy, center, axes, box.half_extents, start_z, spec.ray_backoff, k,
                           distance[window], index[window])
            continue
        t_low = np.full((rows.stop - rows.start, cols.stop - cols.start), -np.inf)
        t_high = np.full_like(t_low, np.inf)
        entry_axis = np.zeros(t_low.shape, dtype=np.int64)
        for axis in range(3):
            a = axes[:, axis]
            origin = a[0] * (gx - center[0]) + a[1] * (gy - center[1]) + a[2] * (start_z - center[2])
            half = box.half_extents[axis]
            if abs(a[2]) <= 1e-12:  # ray parallel to this slab: inside it or missing the box
                outside = np.abs(origin) > half
                t_low = np.where(outside, np.inf, t_low)
                continue
            t1, t2 = (-half - origin) / a[2], (half - origin) / a[2]
            entering = np.minimum(t1, t2)
            later = entering > t_low
            entry_axis = np.where(later, axis, entry_axis)
            t_low = np.where(later, entering, t_low)
            t_high = np.minimum(t_high, np.maximum(t1, t2))
        hit = (t_low <= t_high) & (t_high > 0.0)
        t_entry = np.where(hit, t_low, np.inf) - spec.ray_backoff
        closer = t_entry < distance[window]
        distance[window] = np.where(closer, t_entry, distance[window])
        index[window] = np.where(closer, k, index[window])
        # Outward normal of the entered face: against the ray along that box axis.
        faces = -np.sign(axes[2])[:, None] * box.rotation.T  # (3 axes, xyz world)
        normal[window] = np.where(closer[..., None], faces[entry_axis], normal[window])
    return RayHits(distance=distance, shape_index=index, normal=normal)


_BEHIND = 1e-9  # m: a box this far behind the rays' start cannot round into a hit


def _nearest_entry(gx: np.ndarray, gy: np.ndarray, center: np.ndarray, axes: np.ndarray, half_extents: np.ndarray,
                   start_z: float, backoff: float, k: int, distance: np.ndarray, index: np.ndarray) -> None:
    """One box's slab test over a window, written into `distance` and `index` (views) where
    it is nearer: the arithmetic of the normals path in `cast_rays`, in place. The entry
    parameter is the running maximum of the slabs' near ends: where(entering > t_low) and
    maximum agree on every finite value (a signed zero may differ, and is lost when the
    backoff is subtracted)."""
    t_low = np.full(distance.shape, -np.inf)
    t_high = np.full(distance.shape, np.inf)
    origin, t1 = np.empty_like(t_low), np.empty_like(t_low)
    for axis in range(3):
        a = axes[:, axis]
        np.add(a[0] * (gx - center[0]), a[1] * (gy - center[1]), out=origin)
        origin += a[2] * (start_z - center[2])
        half = half_extents[axis]
        if abs(a[2]) <= 1e-12:  # ray parallel to this slab: inside it or missing the box
            np.abs(origin, out=origin)
            t_low[origin > half] = np.inf
            continue
        np.subtract(-half, origin, out=t1)
        t1 /= a[2]
        np.subtract(half, origin, out=origin)
        origin /= a[2]  # now t2
        t_low = np.maximum(t_low, np.minimum(t1, origin), out=t_low)
        np.minimum(t_high, np.maximum(t1, origin, out=t1), out=t_high)
    missed = (t_low > t_high) | (t_high <= 0.0)
    t_low -= backoff
    t_low[missed] = np.inf
    closer = t_low < distance
    np.copyto(distance, t_low, where=closer)
    index[closer] = k


def _ray_slab(xs: np.ndarray, ys: np.ndarray, start_z: float, end_z: float) -> np.ndarray | None:
    """(8, 3) corners, camera frame, of the box the rays cross from their start to `end_z`
    (None when that is unbounded)."""
    if not np.isfinite(end_z):
        return None
    return np.array([[x, y, z] for x in (xs[0], xs[-1]) for y in (ys[0], ys[-1]) for z in (start_z, end_z)])


def _misses(slab: np.ndarray | None, center: np.ndarray, axes: np.ndarray, half_extents: np.ndarray) -> bool:
    """Whether the rays' slab lies wholly outside the box along one of the box's axes (with
    1 um to spare, far above the rounding of the slab test)."""
    if slab is None:
        return False
    local = (slab - center) @ axes  # corners in the box frame
    return bool(np.any(local.min(axis=0) > half_extents + 1e-6) or np.any(local.max(axis=0) < -half_extents - 1e-6))


def _index_range(centres: np.ndarray, low: float, high: float) -> slice | None:
    start = int(np.searchsorted(centres, low, side="left"))
    stop = int(np.searchsorted(centres, high, side="right"))
    return slice(start, stop) if stop > start else None
