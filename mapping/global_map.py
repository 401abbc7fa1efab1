"""The global map and the registration of egocentric patches into it.

The map lives in the *episode frame* (``mapping.frames``: the start pose is (0, 0, 0)), on a
``GridSpec`` centred on the start that grows when the agent nears an edge (``grow_to_hold``). Channels
(``GlobalMap.data``, ``(4, rows, cols) float32`` in [0, 1]): 0 obstacle, 1 explored, 2 current location,
3 visited.

Registration (as ANS's rotate-then-translate of the egocentric patch, sampled exactly): the egocentric
patch (``projection.EgoMap``: agent at the middle of the bottom edge, looking up the patch) is placed at
the agent's pose and merged into the map. ``MapConfig.fusion = "max"`` (ANS's rule) takes a per-channel
maximum: an obstacle once marked stays. ``fusion = "logodds"`` (the default: a learned mapper's spurious
obstacles would otherwise wall the agent in, ``docs/mapping.md``) keeps an occupancy log-odds per cell instead:
every patch that sees a cell (its explored channel) adds ``hit`` where it marks an obstacle and subtracts
``miss`` where it marks free floor, clipped to +-``clip``; the obstacle channel is the cells with positive
log-odds, so a spurious obstacle of one frame is cleared by the frames that see the floor there. The
explored channel is merged by maximum either way. Each map cell near the agent takes the
patch cell that contains the map cell's centre (nearest-neighbour sampling, computed in floating point
for the cells of a window around the agent), so the result is exactly that of a per-cell loop.

Bumps (``MapConfig.bump_memory``). A forward step that hits something the map does not show (a wall the
mapper missed) is the surest obstacle evidence the agent gets: ``mark_bump`` keeps that cell in a layer of its
own, ``bumped``, which no view clears (the planner treats it as an obstacle: ``blocked``), and forgets what
earlier views marked behind it, as seen from where the agent stands (the cells a mapper saw "through" the
wall). A patch registered later leaves the cells behind a bumped cell alone (``occluded``): the agent cannot
have seen them through it. A cell lies behind a bumped cell b when its bearing from the camera is within b's
angular half-width (half a cell's diagonal at b's range) and it is farther than b by more than half a cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .frames import GridSpec, Pose2D
from .projection import EgoMap

OBSTACLE, EXPLORED, CURRENT, VISITED = 0, 1, 2, 3
FUSIONS = ("max", "logodds")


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
    fusion: str = "logodds"
    """How patches merge into the obstacle channel: logodds or max (ANS) (module docstring)."""
    hit: float = 1.0
    """logodds: added to a seen cell's log-odds where the patch marks an obstacle."""
    miss: float = 0.5
    """logodds: subtracted where the patch marks a seen cell free."""
    clip: float = 4.0
    """logodds: the log-odds stay within +-clip (a cell can change its mind after a few frames)."""
    bump_memory: bool = False
    """Keep the cells the agent bumped into (``mark_bump``) as obstacles that no later view clears, and let no
    view mark a cell behind them (module docstring, "Bumps"). Off by default until measured
    (docs/generalization.md)."""


def _fit(a: int, b: int, n: int, cap: int) -> tuple[int, int]:
    """Shrink the paddings a, b of a side of n cells so that n + a + b <= cap (keeping their ratio)."""
    room = max(cap - n, 0)
    if a + b <= room:
        return a, b
    a2 = room * a // (a + b)
    return a2, room - a2


class GlobalMap:
    """Obstacle / explored / current location / visited channels over ``spec`` (episode frame)."""

    def __init__(self, spec: GridSpec, config: MapConfig | None = None):
        self.spec = spec
        self.data = np.zeros((4, spec.rows, spec.cols), np.float32)
        self.config = config or MapConfig()
        if self.config.fusion not in FUSIONS:
            raise ValueError(f"unknown map fusion '{self.config.fusion}'; choose one of {', '.join(FUSIONS)}")
        self.logodds = np.zeros(spec.shape, np.float32) if self.config.fusion == "logodds" else None
        self.bumped = np.zeros(spec.shape, bool)
        """Cells the agent bumped into (``mark_bump``)."""

    @classmethod
    def centred(cls, config: MapConfig) -> GlobalMap:
        """A ``config.size_m`` square map centred on the episode-frame origin (the start pose)."""
        n = int(round(config.size_m / config.resolution_m))
        half = n * config.resolution_m / 2
        return cls(GridSpec(-half, -half, config.resolution_m, n, n), config)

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
        if self.logodds is not None:
            self.logodds = np.pad(self.logodds, ((top, bottom), (left, right)))
        self.bumped = np.pad(self.bumped, ((top, bottom), (left, right)))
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

    @property
    def blocked(self) -> np.ndarray:
        """What the planner must go around: the obstacle channel and the bumped cells (float, in {0, 1})."""
        if not self.bumped.any():
            return self.data[OBSTACLE]
        return np.maximum(self.data[OBSTACLE], self.bumped.astype(np.float32))

    def mark_bump(self, cell: tuple[int, int], pose: Pose2D, reach_m: float) -> None:
        """The agent at ``pose`` bumped into map cell ``cell`` (row, col): keep it as an obstacle for good and
        forget what views marked behind it within ``reach_m`` (module docstring). A no-op without
        ``bump_memory`` or outside the map."""
        r, c = cell
        if not self.config.bump_memory or not self.spec.in_bounds(r, c):
            return
        self.bumped[r, c] = True
        res = self.spec.resolution_m
        n = int(math.ceil(reach_m / res)) + 1
        pr, pc = self.spec.world_to_cell(pose.x, pose.z)
        r0, r1 = max(pr - n, 0), min(pr + n + 1, self.spec.rows)
        c0, c1 = max(pc - n, 0), min(pc + n + 1, self.spec.cols)
        rr, cc = np.mgrid[r0:r1, c0:c1]
        behind = self.occluded(pose, rr.ravel(), cc.ravel(), only=(r, c)).reshape(rr.shape)
        for ch in (OBSTACLE, EXPLORED):
            self.data[ch, r0:r1, c0:c1][behind] = 0.0
        if self.logodds is not None:
            self.logodds[r0:r1, c0:c1][behind] = 0.0

    def occluded(self, pose: Pose2D, rows: np.ndarray, cols: np.ndarray, only: tuple[int, int] | None = None):
        """(N,) bool: whether map cells (``rows``, ``cols``) lie behind a bumped cell (or behind cell ``only``)
        as seen from ``pose`` (module docstring)."""
        res = self.spec.resolution_m
        if only is not None:
            br, bc = np.array([only[0]]), np.array([only[1]])
        else:
            br, bc = np.nonzero(self.bumped)
        out = np.zeros(len(rows), bool)
        if not len(br) or not len(rows):
            return out

        def polar(r, c):
            x = self.spec.origin_x + (np.asarray(c) + 0.5) * res - pose.x
            z = self.spec.origin_z + (np.asarray(r) + 0.5) * res - pose.z
            return np.arctan2(x, z), np.hypot(x, z)  # any fixed bearing convention: only differences count

        ta, tr = polar(rows, cols)
        ba, brng = polar(br, bc)
        near = brng <= tr.max() + res
        for a, rg in zip(ba[near], brng[near]):
            half = math.atan2(0.71 * res, max(rg, 1e-6))
            d = np.abs((ta - a + math.pi) % (2 * math.pi) - math.pi)
            out |= (d <= half) & (tr > rg + 0.5 * res)
        return out

    def register(self, ego: EgoMap, pose: Pose2D, res_ego: float | None = None) -> None:
        """Merge an egocentric patch observed at ``pose`` (episode frame): every map cell whose centre falls
        inside the patch takes the patch cell containing that centre, merged by per-channel maximum, or for
        the obstacle channel under ``fusion = "logodds"`` by the log-odds update (module docstring)."""
        look = self._lookup(ego.obstacle.shape[0], pose, res_ego)
        if look is None:
            return
        (r0, r1, c0, c1), rr, cc, er, ec = look
        if self.bumped[r0:r1, c0:c1].any():  # nothing is seen through a wall the agent bumped into
            keep = ~self.occluded(pose, r0 + rr, c0 + cc)
            rr, cc, er, ec = rr[keep], cc[keep], er[keep], ec[keep]
        if self.logodds is None:
            channels = ((OBSTACLE, ego.obstacle), (EXPLORED, ego.explored))
        else:
            c = self.config
            obs, seen = ego.obstacle[er, ec] > 0.5, (ego.explored[er, ec] > 0.5) | (ego.obstacle[er, ec] > 0.5)
            lo = self.logodds[r0:r1, c0:c1]
            v = lo[rr, cc] + np.where(obs, c.hit, np.where(seen, -c.miss, 0.0)).astype(np.float32)
            lo[rr, cc] = np.clip(v, -c.clip, c.clip)
            self.data[OBSTACLE, r0:r1, c0:c1][rr, cc] = (lo[rr, cc] > 0).astype(np.float32)
            channels = ((EXPLORED, ego.explored),)
        for ch, patch in channels:
            win = self.data[ch, r0:r1, c0:c1]
            win[rr, cc] = np.maximum(win[rr, cc], patch[er, ec])

    def seen(self, ego: EgoMap, pose: Pose2D, res_ego: float | None = None, level: float = 0.5) -> np.ndarray:
        """(rows, cols) bool: the map cells this patch sees (its explored channel above ``level``), placed as
        ``register`` places it."""
        out = np.zeros(self.spec.shape, bool)
        look = self._lookup(ego.explored.shape[0], pose, res_ego)
        if look is not None:
            (r0, r1, c0, c1), rr, cc, er, ec = look
            out[r0 + rr, c0 + cc] = ego.explored[er, ec] > level
        return out

    def _lookup(self, V: int, pose: Pose2D, res_ego: float | None):
        """For a V x V patch at ``pose``: the map window, its cells inside the patch and their patch cells."""
        res_ego = res_ego or self.spec.resolution_m
        res = self.spec.resolution_m
        # window of the map that the patch can touch (its far corners are sqrt(1.25) V cells away)
        reach = int(math.ceil(V * res_ego / res * 1.12)) + 2
        pr, pc = self.spec.world_to_cell(pose.x, pose.z)
        r0, r1 = max(pr - reach, 0), min(pr + reach + 1, self.spec.rows)
        c0, c1 = max(pc - reach, 0), min(pc + reach + 1, self.spec.cols)
        if r0 >= r1 or c0 >= c1:
            return None
        # map cell centres -> the agent's (forward, right) metres -> egocentric cell (the projection's layout)
        dz = (self.spec.origin_z + (np.arange(r0, r1) + 0.5) * res - pose.z)[:, None]
        dx = (self.spec.origin_x + (np.arange(c0, c1) + 0.5) * res - pose.x)[None, :]
        s, c = math.sin(pose.yaw), math.cos(pose.yaw)
        fwd = -s * dx - c * dz
        right = c * dx - s * dz
        er = V - 1 - np.floor(fwd / res_ego).astype(np.int64)
        ec = V // 2 + np.floor(right / res_ego).astype(np.int64)
        inside = (er >= 0) & (er < V) & (ec >= 0) & (ec < V)
        rr, cc = np.nonzero(inside)
        return (r0, r1, c0, c1), rr, cc, er[rr, cc], ec[rr, cc]

    def mark_agent(self, pose: Pose2D) -> None:
        """Current location (a 3x3 block, cleared each step) and visited (accumulated)."""
        r, c = self.spec.world_to_cell(pose.x, pose.z)
        self.data[CURRENT].fill(0.0)
        if self.spec.in_bounds(r, c):
            self.data[CURRENT, max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] = 1.0
            self.data[VISITED, r, c] = 1.0
