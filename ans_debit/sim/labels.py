"""Privileged labels for training the learned parts: relative pose of the goal camera and visibility.

Relative pose. ``relative_pose(T_w_cur, T_w_goal)`` is the goal camera's pose in the *current* camera's
frame (OpenCV axes: x right, y down, z forward): ``t`` is where the goal camera's centre is, seen from the
current camera, and ``R`` maps goal-camera vectors to current-camera vectors. A goal 1 m straight ahead
gives ``t = (0, 0, 1)``.

Visibility v* (after DEBiT). The fraction of the *goal image's* patches that are visible in the current
observation, so it is not symmetric. For each goal patch (``patch_px`` square, 16 by default: 7 x 7
patches at 112 px) a lattice of ``samples_per_side``^2 pixel centres is unprojected with the goal depth,
moved into the current camera and projected; a sample is visible if it lands in front of the camera,
inside the image, and agrees with the current depth there (``|z - depth| <= abs_tol_m + rel_tol * z``,
the occlusion test). A patch counts as visible when at least ``patch_threshold`` of its samples are.
Samples with no goal depth (a ray that hit nothing) are never visible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mapping.frames import focal_length_px, relative_transform


class RelativePose(NamedTuple):
    """Goal camera pose in the current camera frame: ``t`` (3,) metres, ``R`` (3, 3) rotation."""

    t: np.ndarray
    R: np.ndarray


def relative_pose(T_w_cur: np.ndarray, T_w_goal: np.ndarray) -> RelativePose:
    T = relative_transform(T_w_cur, T_w_goal)
    return RelativePose(T[:3, 3].copy(), T[:3, :3].copy())


@dataclass(frozen=True)
class VisibilityConfig:
    """How v* is computed."""

    patch_px: int = 16
    """Patch side in goal-image pixels (DEBiT's ViT patch)."""
    samples_per_side: int = 4
    """Samples per patch side (4 -> 16 samples per patch)."""
    patch_threshold: float = 0.5
    """A patch is visible when this fraction of its samples is."""
    abs_tol_m: float = 0.05
    """Occlusion test: absolute depth tolerance (metres)."""
    rel_tol: float = 0.03
    """Occlusion test: relative depth tolerance."""


class Visibility(NamedTuple):
    """``v`` in [0, 1]; ``patches`` (gh, gw) per-patch visibility in {0, 1}; ``samples`` the sample fraction."""

    v: float
    patches: np.ndarray
    samples: float


def visibility(
    goal_depth: np.ndarray,
    goal_hfov_deg: float,
    T_w_goal: np.ndarray,
    cur_depth: np.ndarray,
    cur_hfov_deg: float,
    T_w_cur: np.ndarray,
    config: VisibilityConfig = VisibilityConfig(),
) -> Visibility:
    """v*: fraction of goal-image patches visible in the current view (see the module docstring)."""
    Hg, Wg = goal_depth.shape
    H, W = cur_depth.shape
    p, s = config.patch_px, config.samples_per_side
    gh, gw = Hg // p, Wg // p
    if gh == 0 or gw == 0:
        raise ValueError(f"goal image {Wg}x{Hg} is smaller than one {p}px patch")
    # sample pixel centres inside each patch
    offs = (np.arange(s) + 0.5) * (p / s)
    us = (np.arange(gw)[:, None] * p + offs[None]).reshape(-1)  # (gw*s,)
    vs = (np.arange(gh)[:, None] * p + offs[None]).reshape(-1)
    U, V = np.meshgrid(us, vs)  # (gh*s, gw*s)
    z = goal_depth[V.astype(int), U.astype(int)]
    fg = focal_length_px(Wg, goal_hfov_deg)
    Xg = np.stack([(U - Wg / 2) / fg * z, (V - Hg / 2) / fg * z, z], -1).reshape(-1, 3)
    T = relative_transform(T_w_cur, T_w_goal)  # goal cam -> current cam
    Xc = Xg @ T[:3, :3].T + T[:3, 3]
    f = focal_length_px(W, cur_hfov_deg)
    zc = Xc[:, 2]
    front = zc > 1e-3
    zs = np.where(front, zc, 1.0)
    u = Xc[:, 0] / zs * f + W / 2
    v = Xc[:, 1] / zs * f + H / 2
    inside = front & (u >= 0) & (u < W) & (v >= 0) & (v < H) & (z.reshape(-1) > 0)
    ui = np.clip(u.astype(int), 0, W - 1)
    vi = np.clip(v.astype(int), 0, H - 1)
    dc = cur_depth[vi, ui]
    vis = inside & (dc > 0) & (np.abs(zc - dc) <= config.abs_tol_m + config.rel_tol * zc)
    per = vis.reshape(gh, s, gw, s).mean(axis=(1, 3))
    patches = (per >= config.patch_threshold).astype(np.float32)
    return Visibility(float(np.count_nonzero(patches)) / patches.size, patches, float(vis.mean()))


def correspondence(
    src_depth: np.ndarray,
    src_hfov_deg: float,
    T_w_src: np.ndarray,
    dst_depth: np.ndarray,
    dst_hfov_deg: float,
    T_w_dst: np.ndarray,
    config: VisibilityConfig = VisibilityConfig(),
) -> np.ndarray:
    """For each ``patch_px`` patch of the source image (row-major), the patch of the destination image its
    centre pixel lands in (unprojected with the source depth, moved, projected, and passing the occlusion
    test against the destination depth), or -1: (gh * gw,) int64. The target of the cross-attention loss
    (``perception.train``): which goal patch an observation patch should attend to."""
    H, W = src_depth.shape
    Hd, Wd = dst_depth.shape
    p = config.patch_px
    gh, gw = H // p, W // p
    v, u = np.meshgrid((np.arange(gh) + 0.5) * p, (np.arange(gw) + 0.5) * p, indexing="ij")
    z = src_depth[v.astype(int), u.astype(int)].reshape(-1)
    f = focal_length_px(W, src_hfov_deg)
    X = np.stack([(u.reshape(-1) - W / 2) / f * z, (v.reshape(-1) - H / 2) / f * z, z], -1)
    T = relative_transform(T_w_dst, T_w_src)  # source camera -> destination camera
    Xd = X @ T[:3, :3].T + T[:3, 3]
    fd = focal_length_px(Wd, dst_hfov_deg)
    zd = Xd[:, 2]
    zs = np.where(zd > 1e-3, zd, 1.0)
    ud, vd = Xd[:, 0] / zs * fd + Wd / 2, Xd[:, 1] / zs * fd + Hd / 2
    inside = (zd > 1e-3) & (ud >= 0) & (ud < Wd) & (vd >= 0) & (vd < Hd) & (z > 0)
    ui, vi = np.clip(ud.astype(int), 0, Wd - 1), np.clip(vd.astype(int), 0, Hd - 1)
    dd = dst_depth[vi, ui]
    ok = inside & (dd > 0) & (np.abs(zd - dd) <= config.abs_tol_m + config.rel_tol * zd)
    return np.where(ok, (vi // p) * (Wd // p) + ui // p, -1).astype(np.int64)
