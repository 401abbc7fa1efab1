"""Egocentric top-down projection from depth (ANS-style): the ``--mapper depth`` mode and the label
source for the learned mapper.

Egocentric patch (``EgoMap``): ``V x V`` cells of ``resolution_m`` (64 x 5 cm = 3.2 m by default). The
agent stands at the middle of the bottom edge, looking up the patch: row ``V - 1 - floor(f / res)``
holds points ``f`` metres ahead, column ``V // 2 + floor(r / res)`` points ``r`` metres to the right.
Every depth pixel is back-projected (camera intrinsics, camera height and pitch) into agent coordinates
(forward, right, up above the floor); points farther than the patch are dropped. A cell is

- obstacle if some point in it is between ``obstacle_min_height_m`` and ``obstacle_max_height_m`` above
  the floor,
- explored if some point in it (floor or obstacle, below ``obstacle_max_height_m``) was seen,

so, as in ANS, explored = observed floor and obstacles. Pixels with no depth (0) are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .frames import focal_length_px


@dataclass(frozen=True)
class MapperConfig:
    """The egocentric projection."""

    resolution_m: float = 0.05
    """Cell side (metres)."""
    vision_range_cells: int = 64
    """Patch side V (cells): the patch reaches V * resolution_m ahead of the agent."""
    obstacle_min_height_m: float = 0.10
    """Points above this height (over the floor) are obstacles..."""
    obstacle_max_height_m: float = 1.50
    """...up to the agent's height."""
    max_depth_m: float = 10.0
    """Depth readings beyond this are ignored (metres)."""


class EgoMap(NamedTuple):
    """(obstacle, explored), each ``(V, V) float32`` in {0, 1}; layout in the module docstring."""

    obstacle: np.ndarray
    explored: np.ndarray


def depth_to_points(depth: np.ndarray, hfov_deg: float, camera_height_m: float, pitch_rad: float = 0.0):
    """Agent-frame points of a depth image: (forward, right, up-above-floor) arrays of the valid pixels."""
    H, W = depth.shape
    f = focal_length_px(W, hfov_deg)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    x = (u + 0.5 - W / 2) / f * z  # right
    y = (v + 0.5 - H / 2) / f * z  # down
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    # camera pitched up by `pitch`: forward = z cos - (-y) sin ... in agent axes (forward, up)
    forward = z * c - (-y) * s
    up = z * s + (-y) * c
    return forward, x, camera_height_m + up


def project_depth(
    depth: np.ndarray,
    hfov_deg: float,
    camera_height_m: float,
    config: MapperConfig = MapperConfig(),
    pitch_rad: float = 0.0,
) -> EgoMap:
    """The egocentric obstacle / explored patch seen in one depth image."""
    V, res = config.vision_range_cells, config.resolution_m
    valid = (depth > 0) & (depth <= config.max_depth_m)
    fwd, right, h = depth_to_points(np.where(valid, depth, 0.0), hfov_deg, camera_height_m, pitch_rad)
    row = V - 1 - np.floor(fwd / res).astype(np.int64)
    col = V // 2 + np.floor(right / res).astype(np.int64)
    ok = (row >= 0) & (row < V) & (col >= 0) & (col < V) & (fwd >= 0) & (h < config.obstacle_max_height_m)
    obstacle = np.zeros((V, V), np.float32)
    explored = np.zeros((V, V), np.float32)
    explored[row[ok], col[ok]] = 1.0
    ob = ok & (h > config.obstacle_min_height_m)
    obstacle[row[ob], col[ob]] = 1.0
    return EgoMap(obstacle, explored)
