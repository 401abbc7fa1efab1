"""The project's frame conventions, in one place. Every other module converts through these functions.

World (3-D), habitat's convention
    +Y up, metres. An agent at yaw 0 looks along -Z; yaw rotates about +Y (counter-clockwise seen from
    above), so TURN_LEFT adds to yaw. The forward unit vector at yaw ``a`` is ``(-sin a, 0, -cos a)`` and
    the right vector is ``(cos a, 0, -sin a)``. Quaternions are ``[x, y, z, w]``.

Agent pose (2-D)
    ``Pose2D(x, z, yaw)``: position on the floor plane in world X and Z (metres) and yaw (radians).

Camera (3-D), OpenCV's convention
    x right, y down, z forward (optical axis). ``camera_to_world(...)`` gives the 4x4 transform that maps
    camera coordinates to world coordinates. Pitch > 0 looks up. Pixel (u, v) = (column, row); the ray
    through the centre of pixel (u, v) is ``((u + 0.5 - cx) / f, (v + 0.5 - cy) / f, 1)``. Depth is the
    z coordinate in this frame (distance along the optical axis), not the ray length.

Grid (2-D maps, top-down)
    ``GridSpec(origin_x, origin_z, resolution_m, rows, cols)``: cell (row, col) covers
    ``x in [origin_x + col * res, origin_x + (col + 1) * res)`` and
    ``z in [origin_z + row * res, origin_z + (row + 1) * res)``. Rows grow with +Z and columns with +X,
    so an image of the grid (row 0 at the top) is the floor seen from above (+Y towards the viewer).

Episode frame (2-D)
    The world's floor plane moved so that an episode's start pose is ``(0, 0, 0)``: the odometry sensor,
    the agent's map and its pose estimates live here. ``to_episode_frame`` / ``from_episode_frame``
    convert world poses.

Angles are radians inside the code; degrees appear only in configs named ``*_deg``, the CLI and logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class Pose2D(NamedTuple):
    """Agent pose on the floor plane: world X (m), world Z (m), yaw about +Y (rad, 0 = facing -Z)."""

    x: float
    z: float
    yaw: float


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (
        (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
        if isinstance(a, np.ndarray)
        else (a + math.pi) % (2 * math.pi) - math.pi
    )


def yaw_to_quat(yaw: float) -> list[float]:
    """Rotation of ``yaw`` about +Y as a habitat quaternion [x, y, z, w]."""
    return [0.0, math.sin(yaw / 2.0), 0.0, math.cos(yaw / 2.0)]


def quat_to_yaw(q) -> float:
    """Yaw about +Y of a habitat quaternion [x, y, z, w] (any tilt is dropped: the heading of -Z is used)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-9:
        raise ValueError(f"quaternion {list(q)} has zero norm; expected a unit quaternion [x, y, z, w]")
    x, y, z, w = x / n, y / n, z / n, w / n
    # forward = R @ (0, 0, -1): third column of R, negated
    fx = -(2 * (x * z + w * y))
    fz = -(1 - 2 * (x * x + y * y))
    return math.atan2(-fx, -fz)


def forward_vector(yaw: float) -> np.ndarray:
    """Unit vector (world, 3-D) the agent faces at ``yaw``."""
    return np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])


def rot_y(a: float) -> np.ndarray:
    """Rotation about +Y by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    """Rotation about +X by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# Camera axes (x right, y down, z forward) in world coordinates for an agent at yaw 0, pitch 0.
_CAM_AXES_AT_ZERO = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def camera_rotation(yaw: float, pitch: float = 0.0) -> np.ndarray:
    """3x3 rotation taking camera (OpenCV) vectors to world vectors for a camera at ``yaw``, ``pitch``."""
    return rot_y(yaw) @ rot_x(pitch) @ _CAM_AXES_AT_ZERO


def camera_to_world(
    x: float, z: float, yaw: float, height_m: float, pitch: float = 0.0, floor_y: float = 0.0
) -> np.ndarray:
    """4x4 camera-to-world transform of a camera ``height_m`` above a floor at ``floor_y``."""
    T = np.eye(4)
    T[:3, :3] = camera_rotation(yaw, pitch)
    T[:3, 3] = (x, floor_y + height_m, z)
    return T


def relative_transform(T_w_a: np.ndarray, T_w_b: np.ndarray) -> np.ndarray:
    """Pose of frame b expressed in frame a: ``inv(T_w_a) @ T_w_b`` (rigid transforms, 4x4)."""
    R, t = T_w_a[:3, :3], T_w_a[:3, 3]
    inv = np.eye(4)
    inv[:3, :3] = R.T
    inv[:3, 3] = -R.T @ t
    return inv @ T_w_b


def focal_length_px(width_px: int, hfov_deg: float) -> float:
    """Focal length in pixels of a pinhole camera with horizontal FOV ``hfov_deg`` (square pixels)."""
    if not 1.0 <= hfov_deg < 179.0:
        raise ValueError(f"hfov_deg={hfov_deg} is outside [1, 179); give the horizontal field of view in degrees")
    return (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def pixel_rays(width_px: int, height_px: int, hfov_deg: float) -> np.ndarray:
    """Camera-frame ray directions (H*W, 3), z = 1, row-major over pixel centres."""
    f = focal_length_px(width_px, hfov_deg)
    u, v = np.meshgrid(np.arange(width_px) + 0.5 - width_px / 2.0, np.arange(height_px) + 0.5 - height_px / 2.0)
    return np.stack([u / f, v / f, np.ones_like(u)], -1).reshape(-1, 3)


@dataclass(frozen=True)
class GridSpec:
    """A top-down grid over the floor plane (see the module docstring for the axis convention)."""

    origin_x: float
    """World X (m) of the left edge of column 0."""
    origin_z: float
    """World Z (m) of the top edge of row 0."""
    resolution_m: float
    """Cell side (m)."""
    rows: int
    cols: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    def world_to_cell(self, x, z):
        """Cell (row, col) containing world point(s) (x, z); integer arrays or ints. May be out of bounds."""
        col = np.floor((np.asarray(x, dtype=float) - self.origin_x) / self.resolution_m).astype(int)
        row = np.floor((np.asarray(z, dtype=float) - self.origin_z) / self.resolution_m).astype(int)
        if col.ndim == 0:
            return int(row), int(col)
        return row, col

    def cell_to_world(self, row, col):
        """World (x, z) of the centre(s) of cell(s) (row, col)."""
        x = self.origin_x + (np.asarray(col, dtype=float) + 0.5) * self.resolution_m
        z = self.origin_z + (np.asarray(row, dtype=float) + 0.5) * self.resolution_m
        if x.ndim == 0:
            return float(x), float(z)
        return x, z

    def in_bounds(self, row, col):
        row, col = np.asarray(row), np.asarray(col)
        return (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)


def to_episode_frame(start: Pose2D, pose: Pose2D) -> Pose2D:
    """A world pose expressed in the episode frame (start pose at the origin with yaw 0)."""
    dx, dz = pose.x - start.x, pose.z - start.z
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    # rotate by -start.yaw about +Y: x' = c*dx - s*dz, z' = s*dx + c*dz
    return Pose2D(c * dx - s * dz, s * dx + c * dz, float(wrap_angle(pose.yaw - start.yaw)))


def from_episode_frame(start: Pose2D, pose: Pose2D) -> Pose2D:
    """Inverse of ``to_episode_frame``."""
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    dx = c * pose.x + s * pose.z
    dz = -s * pose.x + c * pose.z
    return Pose2D(start.x + dx, start.z + dz, float(wrap_angle(pose.yaw + start.yaw)))


def agent_to_frame(pose: Pose2D, forward_m, right_m):
    """(x, z) in the pose's frame of points ``forward_m`` ahead of and ``right_m`` to the right of an agent
    at ``pose`` (scalars or arrays): forward is (-sin yaw, -cos yaw), right is (cos yaw, -sin yaw)."""
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    f, r = np.asarray(forward_m, float), np.asarray(right_m, float)
    x, z = pose.x - s * f + c * r, pose.z - c * f - s * r
    if x.ndim == 0:
        return float(x), float(z)
    return x, z
