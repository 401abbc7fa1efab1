"""Egocentric occupancy labels from the scene's true occupancy (training-time, privileged: the simulator's
navigable grid, the camera pose and the rendered depth).

The learned mapper's other label source, the depth projection (``mapping.projection``), draws a wall as the
cells its pixels land in, one cell thick, and at range the image rows project 10-15 cm apart, so explored
space comes in stripes. These labels take every cell of the egocentric patch (layout in
``mapping.projection``), find the true class of the floor under its centre in the scene's grid
(``NavGrid.obstacle``: some surface between ``obstacle_min_height_m`` and the agent's height;
``NavGrid.free``: floor and no obstacle; anything else, outside the apartment, is unknown and never
labelled), and decide whether the camera sees it:

- ``visible`` (what the camera could see): a free cell is seen if the floor point at its centre projects
  into the image within ``max_depth_m`` and the ray of that pixel hits the floor there: the surface the
  rendered depth puts at that pixel lies at the floor's height (``FLOOR_TOL_M``) and at the point's depth
  within half the pixel's footprint on the floor (plus half a cell). The rendered depth is the scene's own ray cast,
  so occlusion is exact in 3-D (a low bed hides the floor right behind it and not the floor farther on,
  which a 2-D ray cast on the grid cannot tell), and nothing behind a wall's face leaks in. An obstacle
  cell is seen if any of ``heights`` points between ``obstacle_min_height_m`` and
  ``obstacle_max_height_m`` above its centre is not hidden: its depth is at most the rendered depth at its
  pixel plus a cell and a half's diagonal (so a wall's cells count, their centres inside the wall behind
  its face).
- ``anticipated`` (OccAnt's anticipation target): the true class of every known cell inside the camera's
  horizontal field of view and ``max_depth_m``, seen or hidden; what lies behind a wall or a sofa is
  labelled too.

Both return an ``EgoMap`` (obstacle, explored) in {0, 1}: explored = labelled cells (free or obstacle),
as in the depth projection.
"""

from __future__ import annotations

import math

import numpy as np

from mapping.frames import focal_length_px
from mapping.projection import EgoMap, MapperConfig

FLOOR_TOL_M = 0.04
"""A pixel sees the floor if the surface it hits lies within this of the floor's height."""

LABELS = ("depth", "visible", "anticipated")
"""The label sources of ``train mapper --label``: the depth projection and the two above."""


def _ego_cells_world(T: np.ndarray, V: int, res: float):
    """World (x, z) of the egocentric cell centres (V, V) of a camera with camera-to-world transform ``T``,
    and their (forward, right) offsets (metres) from the camera."""
    rows, cols = np.mgrid[0:V, 0:V]
    fwd = (V - 1 - rows + 0.5) * res
    right = (cols - V // 2 + 0.5) * res
    f3 = T[:3, 2]
    h = math.hypot(float(f3[0]), float(f3[2]))
    if h < 1e-6:
        raise ValueError("the camera looks straight up or down; its egocentric patch has no heading")
    fx, fz = float(f3[0]) / h, float(f3[2]) / h  # the optical axis on the floor plane
    rx, rz = -fz, fx  # right of it (mapping.frames: right = (cos a, -sin a) for forward (-sin a, -cos a))
    x = T[0, 3] + fwd * fx + right * rx
    z = T[2, 3] + fwd * fz + right * rz
    return x, z, fwd, right


def _project(T: np.ndarray, pts: np.ndarray, W: int, H: int, hfov_deg: float):
    """Pixel (u, v) integer indices, the depth z along the optical axis, and whether each world point
    (N, 3) lies in front of the camera and inside the image."""
    R, t = T[:3, :3], T[:3, 3]
    cam = (pts - t) @ R  # = R^T (p - t) row-wise: camera (OpenCV) coordinates
    z = cam[:, 2]
    f = focal_length_px(W, hfov_deg)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(cam[:, 0] / z * f + W / 2.0)
        v = np.floor(cam[:, 1] / z * f + H / 2.0)
    ok = (z > 1e-3) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    return np.where(ok, u, 0).astype(np.int64), np.where(ok, v, 0).astype(np.int64), z, ok


def _hit_height(T: np.ndarray, u, v, d, W: int, H: int, f_px: float) -> np.ndarray:
    """World height (Y) of the surface that pixels (u, v) with depth ``d`` see."""
    ray = np.stack([(u + 0.5 - W / 2.0) / f_px, (v + 0.5 - H / 2.0) / f_px, np.ones(len(u))], 1)
    return (ray * d[:, None]) @ T[1, :3] + T[1, 3]


def occupancy_label(
    grid,
    depth: np.ndarray,
    T: np.ndarray,
    hfov_deg: float,
    mode: str = "visible",
    config: MapperConfig = MapperConfig(),
    heights: int = 8,
) -> EgoMap:
    """The ``visible`` or ``anticipated`` label (module docstring) of one view: ``grid`` has ``spec``,
    ``obstacle``, ``free`` (boolean, over ``spec``) and ``floor_y`` (a ``NavGrid``); ``depth`` (H, W) is the
    rendered depth (0: no reading), ``T`` the camera-to-world transform, ``hfov_deg`` its field of view."""
    if mode not in ("visible", "anticipated"):
        raise ValueError(f"unknown occupancy label '{mode}'; choose visible or anticipated")
    V, res = config.vision_range_cells, config.resolution_m
    x, z, fwd, right = _ego_cells_world(np.asarray(T, float), V, res)
    r, c = grid.spec.world_to_cell(x, z)
    inb = grid.spec.in_bounds(r, c)
    rr, cc = np.where(inb, r, 0), np.where(inb, c, 0)
    obst = inb & grid.obstacle[rr, cc]
    free = inb & grid.free[rr, cc] & ~obst
    H, W = depth.shape
    if mode == "anticipated":
        half = math.radians(hfov_deg) / 2.0
        seen = (np.abs(np.arctan2(right, fwd)) <= half) & (np.hypot(fwd, right) <= config.max_depth_m)
    else:
        seen = np.zeros((V, V), bool)
        flat = seen.reshape(-1)  # a view: writing it marks seen
        cam_h = float(T[1, 3]) - grid.floor_y
        f_px = focal_length_px(W, hfov_deg)
        # free cells: the floor point at the centre, seen where that pixel's own ray hits the floor there
        fi = np.nonzero(free.ravel())[0]
        pts = np.stack([x.ravel()[fi], np.full(len(fi), grid.floor_y), z.ravel()[fi]], 1)
        u, v, zz, ok = _project(T, pts, W, H, hfov_deg)
        d = depth[v, u].astype(np.float64)
        hit_y = _hit_height(T, u, v, d, W, H, f_px) - grid.floor_y
        # the point lies in its pixel: the floor that pixel's centre sees is within half a pixel's footprint (plus
        # half a cell and a centimetre) of it; a wall's base just in front of the point is farther off
        footprint = 0.5 * res + 0.6 * zz**2 / max(cam_h * f_px, 1e-6) + 0.01
        vis = ok & (d > 0) & (zz <= config.max_depth_m) & (np.abs(zz - d) <= footprint) & (np.abs(hit_y) <= FLOOR_TOL_M)
        flat[fi[vis]] = True
        # obstacle cells: points up the band above the centre, seen unless something lies in front of them
        oi = np.nonzero(obst.ravel())[0]
        if len(oi):
            hs = np.linspace(config.obstacle_min_height_m, config.obstacle_max_height_m, max(1, heights))
            px = np.repeat(x.ravel()[oi], len(hs))
            pz = np.repeat(z.ravel()[oi], len(hs))
            py = grid.floor_y + np.tile(hs, len(oi))
            u, v, zz, ok = _project(T, np.stack([px, py, pz], 1), W, H, hfov_deg)
            d = depth[v, u].astype(np.float64)
            tol = 1.5 * math.sqrt(2.0) * res + zz / max(f_px, 1e-6)  # the point may sit up to this behind the face
            vis = (ok & (d > 0) & (zz <= config.max_depth_m) & (zz <= d + tol)).reshape(len(oi), len(hs))
            flat[oi[vis.any(1)]] = True
    explored = seen & (obst | free)
    return EgoMap((explored & obst).astype(np.float32), explored.astype(np.float32))
