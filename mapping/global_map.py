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
    """Global map size and growth."""

    resolution_m: float = 0.05
    """Cell side (metres)."""
    size_m: float = 24.0
    """Side of the square map at the start of an episode (metres), centred on the start pose (ANS: 24 m)."""
    grow_margin_m: float = 4.0
    """The map grows when the agent comes closer than this to one of its edges (metres)..."""
    grow_step_m: float = 8.0
    """...by this much on that side (metres)."""
    max_size_m: float = 200.0
    """It stops growing at this side length (metres)."""


def ego_cell_to_agent(row, col, V: int, res: float):
    """Agent-frame (forward, right) metres of egocentric cell centres."""
    fwd = (V - 1 - np.asarray(row, float) + 0.5) * res
    right = (np.asarray(col, float) - V // 2 + 0.5) * res
    return fwd, right


def _fit(a: int, b: int, n: int, cap: int) -> tuple[int, int]:
    """Shrink the paddings a, b of a side of n cells so that n + a + b <= cap (keeping their ratio)."""
    room = max(cap - n, 0)
    if a + b <= room:
        return a, b
    a2 = room * a // (a + b)
    return a2, room - a2


class GlobalMap:
    """Obstacle / explored / current location / visited channels over ``spec`` (episode frame)."""

    def __init__(self, spec: GridSpec):
        self.spec = spec
        self.data = np.zeros((4, spec.rows, spec.cols), np.float32)

    @classmethod
    def centred(cls, config: MapConfig) -> GlobalMap:
        """A ``config.size_m`` square map centred on the episode-frame origin (the start pose)."""
        n = int(round(config.size_m / config.resolution_m))
        half = n * config.resolution_m / 2
        return cls(GridSpec(-half, -half, config.resolution_m, n, n))

    def grow_to_hold(self, pose: Pose2D, config: MapConfig) -> tuple[int, int]:
        """Pad the map so that ``pose`` is at least ``config.grow_margin_m`` inside every edge (in steps of
        ``grow_step_m``, up to ``max_size_m`` a side). Returns the (rows, cols) added at the top and on the
        left: every cell index held elsewhere must shift by them."""
        s = self.spec
        res = s.resolution_m
        margin = int(math.ceil(config.grow_margin_m / res))
        step = max(int(math.ceil(config.grow_step_m / res)), 1)
        cap = int(round(config.max_size_m / res))
        r, c = s.world_to_cell(pose.x, pose.z)

        def need(near: int) -> int:  # cells to add on a side whose edge is `near` cells from the agent
            return 0 if near >= margin else step * int(math.ceil((margin - near) / step))

        top, bottom = need(r), need(s.rows - 1 - r)
        left, right = need(c), need(s.cols - 1 - c)
        top, bottom = _fit(top, bottom, s.rows, cap)
        left, right = _fit(left, right, s.cols, cap)
        if not (top or bottom or left or right):
            return (0, 0)
        self.data = np.pad(self.data, ((0, 0), (top, bottom), (left, right)))
        self.spec = GridSpec(
            s.origin_x - left * res, s.origin_z - top * res, res, s.rows + top + bottom, s.cols + left + right
        )
        return (top, left)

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
