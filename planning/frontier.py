"""Global policies: (map, pose) -> long-term goal cell. The first one is frontier-based.

``GlobalPolicy`` is the interface: ``__call__(obstacle, explored, agent_cell) -> (row, col) | None``,
called every ``update_every_steps`` by the agent (ANS: 25), and ``reset()`` per episode.

Frontier policy. Frontier cells are explored, non-obstacle cells with an unexplored 4-neighbour, away
from obstacles (not within the planner's dilation). They are grouped into 8-connected clusters; clusters
smaller than ``min_cluster_cells`` are ignored. One fast-marching pass from the agent gives each
cluster's geodesic distance d (cells, over the dilated free space, unexplored counts as free). Utility:

    U = size / (1 + d * resolution_m / distance_scale_m)

(bigger and closer frontiers first; with ``start_distance_scale_m`` s, also divided by 1 + D / s, D the
cluster's geodesic distance from the episode's start). The goal is the cluster's cell nearest to its centroid.
Oscillation: the current goal is kept while a frontier cluster is still within ``keep_radius_cells`` of
it and its utility is at least ``1 / switch_ratio`` of the best one; goals the agent reached, or that
became unreachable, are blacklisted (frontier cells within ``blacklist_radius_cells`` of them are
dropped). Without frontiers it returns None.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from .fmm import disk, fmm_distance


class GlobalPolicy(Protocol):
    def reset(self) -> None: ...

    def shift(self, top: int, left: int) -> None: ...

    def forget_goal(self, failed: bool = True) -> None: ...

    def __call__(
        self, obstacle: np.ndarray, explored: np.ndarray, agent_cell: tuple[int, int]
    ) -> tuple[int, int] | None: ...


@dataclass(frozen=True)
class FrontierConfig:
    """Frontier selection."""

    min_cluster_cells: int = 6
    """Smaller frontier clusters are noise."""
    distance_scale_m: float = 3.0
    """Distance at which a frontier's utility halves (metres)."""
    switch_ratio: float = 1.5
    """A new frontier must be this much better than the current goal's to replace it."""
    keep_radius_cells: int = 10
    """The current goal survives while a frontier cell is this close to it (cells)."""
    blacklist_radius_cells: int = 12
    """Frontier cells this close to a reached / failed goal are ignored (cells)."""
    obstacle_dilation_cells: int = 3
    """Free space for the distance pass and frontier cells keeps this far from obstacles (cells)."""
    start_distance_scale_m: float | None = None
    """Search outward from the start: a frontier's utility is also divided by (1 + D / this), D its geodesic
    distance from where the episode began (the agent's cell at this policy's first call in the episode; metres).
    An ImageNav goal lies a few metres from the start, and without this term the agent follows big frontiers far
    away. None: off (pure exploration)."""


class FrontierPolicy:
    def __init__(self, config: FrontierConfig = FrontierConfig(), resolution_m: float = 0.05):
        """``resolution_m``: the map's cell side (metres)."""
        self.config = config
        self.resolution_m = resolution_m
        self.reset()

    def reset(self) -> None:
        self.goal: tuple[int, int] | None = None
        self.start: tuple[int, int] | None = None
        self.blacklist: list[tuple[int, int]] = []
        self.last_frontiers: np.ndarray | None = None

    def shift(self, top: int, left: int) -> None:
        """Follow a map that grew by ``top`` rows and ``left`` columns at its start."""
        if self.goal is not None:
            self.goal = (self.goal[0] + top, self.goal[1] + left)
        if self.start is not None:
            self.start = (self.start[0] + top, self.start[1] + left)
        self.blacklist = [(r + top, c + left) for r, c in self.blacklist]
        self.last_frontiers = None

    def forget_goal(self, failed: bool = True) -> None:
        """Drop the current goal (reached or unreachable); it is blacklisted."""
        if self.goal is not None and failed:
            self.blacklist.append(self.goal)
        self.goal = None

    def frontier_cells(
        self,
        obstacle: np.ndarray,
        explored: np.ndarray,
        offset: tuple[int, int] = (0, 0),
        dilated: np.ndarray | None = None,
    ) -> np.ndarray:
        """Frontier mask of a (sub)map whose cell (0, 0) is map cell ``offset`` (``dilated``: the obstacles
        already dilated by ``obstacle_dilation_cells``, if the caller has them)."""
        cfg = self.config
        ob = (
            dilated
            if dilated is not None
            else (cv2.dilate((obstacle > 0.5).astype(np.uint8), disk(cfg.obstacle_dilation_cells)) > 0)
        )
        ex = explored > 0.5
        unk = ~ex
        nb = np.zeros_like(ex)
        nb[1:] |= unk[:-1]
        nb[:-1] |= unk[1:]
        nb[:, 1:] |= unk[:, :-1]
        nb[:, :-1] |= unk[:, 1:]
        fr = ex & ~ob & nb
        if self.blacklist:
            rows = np.arange(fr.shape[0])[:, None] + offset[0]
            cols = np.arange(fr.shape[1])[None, :] + offset[1]
            for r, c in self.blacklist:
                fr &= (rows - r) ** 2 + (cols - c) ** 2 > cfg.blacklist_radius_cells**2
        return fr

    def __call__(
        self, obstacle: np.ndarray, explored: np.ndarray, agent_cell: tuple[int, int]
    ) -> tuple[int, int] | None:
        cfg = self.config
        ar, ac = int(agent_cell[0]), int(agent_cell[1])
        if self.start is None:
            self.start = (ar, ac)
        # work in the bounding box of the explored area (plus the agent), with a margin
        er, ec = np.nonzero(explored[::4, ::4] > 0.5)
        m = 12
        r0 = max(min(ar, er.min() * 4 if len(er) else ar) - m, 0)
        r1 = min(max(ar, er.max() * 4 + 3 if len(er) else ar) + m + 1, explored.shape[0])
        c0 = max(min(ac, ec.min() * 4 if len(ec) else ac) - m, 0)
        c1 = min(max(ac, ec.max() * 4 + 3 if len(ec) else ac) + m + 1, explored.shape[1])
        ob_w, ex_w = obstacle[r0:r1, c0:c1], explored[r0:r1, c0:c1]
        dil = cv2.dilate((ob_w > 0.5).astype(np.uint8), disk(cfg.obstacle_dilation_cells)) > 0
        fr = self.frontier_cells(ob_w, ex_w, (r0, c0), dilated=dil)
        full = np.zeros(explored.shape, bool)
        full[r0:r1, c0:c1] = fr
        self.last_frontiers = full
        n, labels, stats, cents = cv2.connectedComponentsWithStats(fr.astype(np.uint8), connectivity=8)
        if n <= 1:
            self.goal = None
            return None
        trav = ~dil
        la, lc = ar - r0, ac - c0
        trav[max(la - 1, 0) : la + 2, max(lc - 1, 0) : lc + 2] = True
        src = np.zeros(fr.shape, bool)
        src[la, lc] = True
        dist = fmm_distance(trav, src)
        dist_start = None
        if cfg.start_distance_scale_m is not None:
            sr, sc = self.start[0] - r0, self.start[1] - c0
            if 0 <= sr < trav.shape[0] and 0 <= sc < trav.shape[1]:
                t2 = trav.copy()
                t2[max(sr - 1, 0) : sr + 2, max(sc - 1, 0) : sc + 2] = True
                s2 = np.zeros(fr.shape, bool)
                s2[sr, sc] = True
                dist_start = fmm_distance(t2, s2)
        best, best_u = None, -1.0
        utils = []
        ys, xs = np.nonzero(labels)
        lab = labels[ys, xs]
        order = np.argsort(lab, kind="stable")
        ys, xs, lab = ys[order], xs[order], lab[order]
        bounds = np.searchsorted(lab, np.arange(1, n + 1))
        for k in range(1, n):
            size = stats[k, cv2.CC_STAT_AREA]
            if size < cfg.min_cluster_cells:
                continue
            cy_, cx_ = ys[bounds[k - 1] : bounds[k]], xs[bounds[k - 1] : bounds[k]]
            d = dist[cy_, cx_]
            fin = np.isfinite(d)
            if not fin.any():
                continue
            dmin = float(d[fin].min())
            u = size / (1.0 + dmin * self.resolution_m / cfg.distance_scale_m)
            if dist_start is not None:
                ds = dist_start[cy_, cx_]
                ds = ds[np.isfinite(ds)]
                if len(ds):
                    u /= 1.0 + float(ds.min()) * self.resolution_m / cfg.start_distance_scale_m
            cy, cx = cents[k][1], cents[k][0]
            ry, rx = cy_[fin], cx_[fin]
            j = int(np.argmin((ry - cy) ** 2 + (rx - cx) ** 2))
            cell = (int(ry[j]) + r0, int(rx[j]) + c0)
            utils.append((u, cell, k))
            if u > best_u:
                best, best_u = cell, u
        if best is None:
            self.goal = None
            return None
        B = cfg.blacklist_radius_cells
        if self.goal is not None and any(
            (self.goal[0] - r) ** 2 + (self.goal[1] - c) ** 2 <= B * B for r, c in self.blacklist
        ):
            self.goal = None  # dropped by the caller without forget_goal (a policy that falls back on this one)
        if self.goal is not None:  # keep the current goal while its frontier survives and is competitive
            gr, gc = self.goal[0] - r0, self.goal[1] - c0
            R = cfg.keep_radius_cells
            ys0, ys1 = max(gr - R, 0), min(gr + R + 1, labels.shape[0])
            xs0, xs1 = max(gc - R, 0), min(gc + R + 1, labels.shape[1])
            near = set(np.unique(labels[ys0:ys1, xs0:xs1]).tolist()) - {0} if ys0 < ys1 and xs0 < xs1 else set()
            for u, _cell, k in utils:
                if k in near and u * cfg.switch_ratio >= best_u:
                    return self.goal
        self.goal = best
        return best
