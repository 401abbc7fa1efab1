"""The global map and the registration of egocentric patches into it.

The map lives in the *episode frame* (``mapping.frames``: the start pose is (0, 0, 0)), on a
``GridSpec`` centred on the start. Channels (``GlobalMap.data``, ``(4, rows, cols) float32`` in [0, 1]):
0 obstacle, 1 explored, 2 current location, 3 visited.

Registration (as ANS, with an affine warp instead of ``affine_grid``/``grid_sample``): the egocentric
patch (``projection.EgoMap``: agent at the middle of the bottom edge, looking up the patch) is rotated by
the agent's yaw and translated to its position, then merged into the map by a per-channel maximum.
The warp is computed in a window around the agent only, with nearest-neighbour sampling, so a patch cell
lands in the map cell that contains its centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .frames import GridSpec, Pose2D
from .projection import EgoMap

OBSTACLE, EXPLORED, CURRENT, VISITED = 0, 1, 2, 3


@dataclass(frozen=True)
class MapConfig:
    """Global map size."""

    resolution_m: float = 0.05
    """Cell side (metres)."""
    size_m: float = 24.0
    """Side of the square map (metres), centred on the start; larger scenes get a larger map."""


def map_size_for(extent_from_start_m: float, base_m: float = 24.0, step_m: float = 4.0) -> float:
    """The map side (metres) that holds every point within ``extent_from_start_m`` of the start."""
    need = 2.0 * extent_from_start_m + 2.0
    return base_m if need <= base_m else math.ceil(need / step_m) * step_m


def ego_cell_to_agent(row, col, V: int, res: float):
    """Agent-frame (forward, right) metres of egocentric cell centres."""
    fwd = (V - 1 - np.asarray(row, float) + 0.5) * res
    right = (np.asarray(col, float) - V // 2 + 0.5) * res
    return fwd, right


def agent_to_frame(pose: Pose2D, fwd, right):
    """Episode-frame (x, z) of points ``fwd`` metres ahead of and ``right`` metres right of ``pose``."""
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    x = pose.x - s * np.asarray(fwd) + c * np.asarray(right)
    z = pose.z - c * np.asarray(fwd) - s * np.asarray(right)
    return x, z


class GlobalMap:
    """Obstacle / explored / current location / visited channels over ``spec`` (episode frame)."""

    def __init__(self, spec: GridSpec):
        self.spec = spec
        self.data = np.zeros((4, spec.rows, spec.cols), np.float32)

    @classmethod
    def centred(cls, config: MapConfig, size_m: float | None = None) -> GlobalMap:
        size = size_m or config.size_m
        n = int(round(size / config.resolution_m))
        return cls(GridSpec(-size / 2, -size / 2, config.resolution_m, n, n))

    @property
    def obstacle(self) -> np.ndarray:
        return self.data[OBSTACLE]

    @property
    def explored(self) -> np.ndarray:
        return self.data[EXPLORED]

    def ego_to_map_affine(self, pose: Pose2D, V: int, res_ego: float) -> np.ndarray:
        """2x3 affine taking egocentric (col, row) pixel coordinates (cell centres at +0.5) to map (col, row)."""
        s, c = math.sin(pose.yaw), math.cos(pose.yaw)
        sc = res_ego / self.spec.resolution_m
        # agent-frame metres of ego pixel (u, v): fwd = (V - v) * res, right = (u - V//2) * res
        # frame x = px - s*fwd + c*right ; z = pz - c*fwd - s*right ; map col = (x - ox)/r, row = (z - oz)/r
        ox, oz, r = self.spec.origin_x, self.spec.origin_z, self.spec.resolution_m
        A = np.array([[c * sc, s * sc, 0.0], [-s * sc, c * sc, 0.0]])
        # constant terms: u = V//2, v = V at the agent's position
        A[0, 2] = (pose.x - ox) / r - (c * sc * (V // 2) + s * sc * V)
        A[1, 2] = (pose.z - oz) / r - (-s * sc * (V // 2) + c * sc * V)
        return A

    def register(self, ego: EgoMap, pose: Pose2D, res_ego: float | None = None) -> None:
        """Merge an egocentric patch observed at ``pose`` (episode frame) by per-channel maximum."""
        V = ego.obstacle.shape[0]
        res_ego = res_ego or self.spec.resolution_m
        A = self.ego_to_map_affine(pose, V, res_ego)
        # window of the map that the rotated patch can touch
        reach = int(math.ceil(V * res_ego / self.spec.resolution_m * 1.5)) + 2
        pr, pc = self.spec.world_to_cell(pose.x, pose.z)
        r0, r1 = max(pr - reach, 0), min(pr + reach + 1, self.spec.rows)
        c0, c1 = max(pc - reach, 0), min(pc + reach + 1, self.spec.cols)
        if r0 >= r1 or c0 >= c1:
            return
        Aw = A.copy()
        Aw[:, 2] += A[:, :2] @ [0.5, 0.5] - 0.5  # OpenCV puts pixel centres at integer coordinates
        Aw[0, 2] -= c0
        Aw[1, 2] -= r0
        stack = np.stack([ego.obstacle, ego.explored], -1).astype(np.float32)
        warped = cv2.warpAffine(
            stack, Aw, (c1 - c0, r1 - r0), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        if warped.ndim == 2:
            warped = warped[..., None]
        win = self.data[:2, r0:r1, c0:c1]
        np.maximum(win, np.moveaxis(warped, -1, 0), out=win)

    def mark_agent(self, pose: Pose2D) -> None:
        """Current location (a 3x3 block, cleared each step) and visited (accumulated)."""
        r, c = self.spec.world_to_cell(pose.x, pose.z)
        self.data[CURRENT].fill(0.0)
        if self.spec.in_bounds(r, c):
            self.data[CURRENT, max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] = 1.0
            self.data[VISITED, r, c] = 1.0
