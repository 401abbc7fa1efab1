"""The navigable grid: derived from scene geometry, with geodesic distances by fast marching (scikit-fmm).

Derivation (the same for procedural apartments, imported meshes and floor plans), on cells of
``resolution_m`` (5 cm by default), grid axes as in ``mapping.frames.GridSpec``:

1. floor: a ray cast straight down from ``obstacle_min_height_m`` above the floor at each cell centre
   hits a front-facing surface within ``floor_tolerance_m`` of the floor height (a ray that starts inside
   a closed solid hits a back face instead and does not count);
2. obstacle: some surface point lies between ``obstacle_min_height_m`` and ``agent_height_m`` above
   the floor; every triangle in that band is sampled on a barycentric lattice no coarser than half a cell,
   so thin walls leave no holes;
3. free = floor and not obstacle; the agent's centre needs ``agent_radius_m`` of clearance: a cell is
   navigable if the nearest non-free cell centre is at least ``agent_radius_m + resolution_m / 2`` away;
4. the navigable grid keeps one 4-connected component: the one holding ``start`` if given, else the
   largest.

Geodesics. ``geodesic_field(goal)`` solves the eikonal equation on the navigable cells (scikit-fmm,
second order) from a zero level set drawn as a small circle around the exact goal point, so distances are
sub-cell accurate; unreachable cells are ``inf``. Values between cell centres are interpolated bilinearly
over the reachable neighbours.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import open3d as o3d
import skfmm

from mapping.frames import GridSpec


class Geometry(Protocol):
    """What a grid is derived from: a triangle mesh, its bounds and its floor height (``scene.Scene`` is one;
    this module knows no scene, so the scene module may build its grid from here without a cycle)."""

    scene_id: str
    floor_y: float
    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class NavGridConfig:
    """How the navigable grid is derived from geometry."""

    resolution_m: float = 0.05
    """Cell side (metres)."""
    agent_radius_m: float = 0.10
    """Agent body radius (metres): the clearance its centre needs."""
    agent_height_m: float = 1.5
    """Agent height (metres): surfaces above it are not obstacles."""
    obstacle_min_height_m: float = 0.10
    """Surfaces lower than this above the floor (rugs, thresholds) are not obstacles (metres)."""
    floor_tolerance_m: float = 0.15
    """A downward hit within this of the floor height counts as floor (metres)."""
    margin_m: float = 0.5
    """Empty border around the scene's extent (metres)."""


class NavGrid:
    """Boolean grids over ``spec``: ``floor``, ``obstacle``, ``free`` (= floor and not obstacle, all
    components, no clearance) and ``navigable`` (where the agent's centre may be)."""

    def __init__(
        self,
        spec: GridSpec,
        floor: np.ndarray,
        obstacle: np.ndarray,
        navigable: np.ndarray,
        config: NavGridConfig,
        floor_y: float = 0.0,
    ):
        assert floor.shape == obstacle.shape == navigable.shape == spec.shape
        self.spec = spec
        self.floor = floor
        self.obstacle = obstacle
        self.free = floor & ~obstacle
        self.navigable = navigable
        self.config = config
        self.floor_y = floor_y
        self._fields: OrderedDict = OrderedDict()
        self._nav_cells = None

    # ------------------------------------------------------------------ queries
    @property
    def navigable_area_m2(self) -> float:
        return float(self.navigable.sum()) * self.spec.resolution_m**2

    def is_navigable(self, x, z):
        """Whether world point(s) (x, z) lie in navigable cells (False outside the grid)."""
        r, c = self.spec.world_to_cell(np.asarray(x, float), np.asarray(z, float))
        r, c = np.asarray(r), np.asarray(c)
        ok = self.spec.in_bounds(r, c)
        out = np.zeros(r.shape, bool)
        out[ok] = self.navigable[r[ok], c[ok]]
        return bool(out) if out.ndim == 0 else out

    def segment_free(self, x0: float, z0: float, x1: float, z1: float) -> bool:
        """Whether the straight segment between two points stays in navigable cells (sampled at res/4)."""
        n = max(2, int(math.ceil(math.hypot(x1 - x0, z1 - z0) / (self.spec.resolution_m / 4))) + 1)
        t = np.linspace(0, 1, n)
        return bool(np.all(self.is_navigable(x0 + t * (x1 - x0), z0 + t * (z1 - z0))))

    def _cells(self):
        if self._nav_cells is None:
            r, c = np.nonzero(self.navigable)
            self._nav_cells = (r, c)
        return self._nav_cells

    def sample_navigable(self, rng: np.random.Generator, n: int = 1) -> np.ndarray:
        """``n`` uniformly random navigable points (n, 2) as world (x, z)."""
        r, c = self._cells()
        if len(r) == 0:
            raise ValueError("the scene has no navigable cells")
        k = rng.integers(0, len(r), n)
        x, z = self.spec.cell_to_world(r[k], c[k])
        jit = (rng.random((n, 2)) - 0.5) * self.spec.resolution_m * 0.98
        return np.stack([x + jit[:, 0], z + jit[:, 1]], -1)

    def snap(self, x: float, z: float) -> tuple[float, float]:
        """The navigable cell centre nearest to (x, z) (the point itself if it is navigable)."""
        if self.is_navigable(x, z):
            return float(x), float(z)
        r, c = self._cells()
        cx, cz = self.spec.cell_to_world(r, c)
        k = int(np.argmin((cx - x) ** 2 + (cz - z) ** 2))
        return float(cx[k]), float(cz[k])

    # ------------------------------------------------------------------ geodesics
    def geodesic_field(self, goal_x: float, goal_z: float) -> np.ndarray:
        """Geodesic distance (metres) from every cell centre to the goal point; ``inf`` where unreachable.
        The goal is snapped to the nearest navigable cell if it is not navigable. Cached (LRU of 8)."""
        gx, gz = self.snap(goal_x, goal_z)
        key = ("pt", round(gx, 4), round(gz, 4))
        if key in self._fields:
            self._fields.move_to_end(key)
            return self._fields[key]
        res = self.spec.resolution_m
        cx = self.spec.origin_x + (np.arange(self.spec.cols) + 0.5) * res
        cz = self.spec.origin_z + (np.arange(self.spec.rows) + 0.5) * res
        eu = np.hypot(cx[None, :] - gx, cz[:, None] - gz)
        r0 = 0.75 * res
        field = self._fmm(eu - r0, self.navigable) + r0
        inside = (eu <= r0) & self.navigable
        field[inside] = eu[inside]
        return self._remember(key, field)

    def geodesic_field_to_mask(self, goal_mask: np.ndarray, key=None) -> np.ndarray:
        """Geodesic distance (metres) from every cell to the nearest cell of ``goal_mask`` (e.g. an object's
        footprint, which may be non-navigable); 0 on the mask, ``inf`` where unreachable."""
        if key is not None and key in self._fields:
            return self._fields[key]
        phi = np.where(goal_mask, -0.5, 0.5) * self.spec.resolution_m
        # the clearance band around the mask joins it to the navigable cells
        k = int(math.ceil(self.config.agent_radius_m / self.spec.resolution_m)) + 2
        near = cv2.dilate(goal_mask.astype(np.uint8), np.ones((2 * k + 1, 2 * k + 1), np.uint8)) > 0
        domain = self.navigable | goal_mask | (self.free & near)
        field = self._fmm(phi, domain) + 0.5 * self.spec.resolution_m
        field[goal_mask] = 0.0
        return self._remember(key, field) if key is not None else field

    def _fmm(self, phi: np.ndarray, domain: np.ndarray) -> np.ndarray:
        if not np.any(phi[domain] <= 0) or not np.any(phi[domain] > 0):
            out = np.full(phi.shape, np.inf)
            out[domain & (phi <= 0)] = 0.0
            return out
        try:
            d = skfmm.distance(np.ma.MaskedArray(phi, ~domain), dx=self.spec.resolution_m, order=2)
        except ValueError:  # the goal set does not touch the domain: nothing is reachable
            out = np.full(phi.shape, np.inf)
            out[domain & (phi <= 0)] = 0.0
            return out
        out = np.asarray(np.ma.filled(d.astype(float), np.inf))
        out[~domain] = np.inf
        out[np.ma.getmaskarray(d)] = np.inf
        return out

    def _remember(self, key, field):
        self._fields[key] = field
        while len(self._fields) > 8:
            self._fields.popitem(last=False)
        return field

    def sample_field(self, field: np.ndarray, x: float, z: float) -> float:
        """Bilinear interpolation of a per-cell field at world (x, z) over its finite neighbours."""
        res = self.spec.resolution_m
        fc = (x - self.spec.origin_x) / res - 0.5
        fr = (z - self.spec.origin_z) / res - 0.5
        c0, r0 = int(math.floor(fc)), int(math.floor(fr))
        num, den = 0.0, 0.0
        for dr in (0, 1):
            for dc in (0, 1):
                r, c = r0 + dr, c0 + dc
                if 0 <= r < self.spec.rows and 0 <= c < self.spec.cols and math.isfinite(field[r, c]):
                    w = (1 - abs(fr - r)) * (1 - abs(fc - c))
                    num += w * field[r, c]
                    den += w
        if den > 1e-9:
            return num / den
        r, c = self.spec.world_to_cell(x, z)
        if 0 <= r < self.spec.rows and 0 <= c < self.spec.cols:
            return float(field[r, c])
        return math.inf

    def geodesic_distance(self, start_x: float, start_z: float, goal_x: float, goal_z: float) -> float:
        """Geodesic distance (metres) between two points over navigable cells (``inf`` if unreachable). Never
        less than the straight-line distance (which the first-order error of fast marching can undercut)."""
        gx, gz = self.snap(goal_x, goal_z)
        d = self.sample_field(self.geodesic_field(gx, gz), start_x, start_z)
        return max(d, math.hypot(start_x - gx, start_z - gz)) if math.isfinite(d) else d

    def shortest_path(self, start_x: float, start_z: float, goal_x: float, goal_z: float) -> np.ndarray:
        """Points (N, 2) world (x, z) from start to goal along the steepest descent of the geodesic field
        (8-connected steps between cell centres, start and goal included). Empty if unreachable."""
        field = self.geodesic_field(goal_x, goal_z)
        path = self.descend(field, start_x, start_z)
        if len(path) == 0:
            return path
        return np.concatenate([path, [[goal_x, goal_z]]])

    def descend(self, field: np.ndarray, x: float, z: float, max_steps: int | None = None) -> np.ndarray:
        """Steepest-descent walk over cell centres of a distance ``field`` from world (x, z) until a local
        minimum (the goal): points (N, 2), the start included. Empty if the start is unreachable."""
        r, c = self.spec.world_to_cell(x, z)
        if not (self.spec.in_bounds(r, c) and math.isfinite(field[r, c])):
            return np.zeros((0, 2))
        pts = [(x, z)]
        pad = np.pad(field, 1, constant_values=np.inf)
        steps = 0
        limit = max_steps if max_steps is not None else self.spec.rows * self.spec.cols
        while steps < limit:
            win = pad[r : r + 3, c : c + 3]
            k = int(np.argmin(win))
            dr, dc = divmod(k, 3)
            if win[dr, dc] >= field[r, c]:
                break
            r, c = r + dr - 1, c + dc - 1
            pts.append(self.spec.cell_to_world(r, c))
            steps += 1
        return np.asarray(pts, float)

    def components(self) -> int:
        n, _ = cv2.connectedComponents(self.navigable.astype(np.uint8), connectivity=4)
        return n - 1


# ---------------------------------------------------------------------- derivation from geometry
def _band_points(V: np.ndarray, lo: float, hi: float, spacing: float, chunk: int = 1_500_000) -> np.ndarray:
    """Surface points (N, 3) of triangles ``V`` (T, 3, 3) with height in [lo, hi], on barycentric lattices
    no coarser than ``spacing``."""
    ymin, ymax = V[:, :, 1].min(1), V[:, :, 1].max(1)
    V = V[(ymax >= lo) & (ymin <= hi)]
    if len(V) == 0:
        return np.zeros((0, 3))
    e = np.stack(
        [
            np.linalg.norm(V[:, 1] - V[:, 0], axis=1),
            np.linalg.norm(V[:, 2] - V[:, 1], axis=1),
            np.linalg.norm(V[:, 0] - V[:, 2], axis=1),
        ],
        1,
    ).max(1)
    n = np.clip(np.ceil(e / spacing), 1, 800).astype(int)
    out = []
    for k in np.unique(n):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        m = (i + j) <= k
        bary = np.stack([i[m], j[m], k - i[m] - j[m]], -1).astype(np.float64) / k  # (K, 3)
        tris = V[n == k]
        step = max(1, chunk // len(bary))
        for s in range(0, len(tris), step):
            P = np.einsum("kc,tcd->tkd", bary, tris[s : s + step]).reshape(-1, 3)
            out.append(P[(P[:, 1] >= lo) & (P[:, 1] <= hi)])
    return np.concatenate(out) if out else np.zeros((0, 3))


def grid_spec_for(scene: Geometry, resolution_m: float, margin_m: float) -> GridSpec:
    lo, hi = scene.bounds
    ox, oz = float(lo[0]) - margin_m, float(lo[2]) - margin_m
    cols = int(math.ceil((float(hi[0]) + margin_m - ox) / resolution_m))
    rows = int(math.ceil((float(hi[2]) + margin_m - oz) / resolution_m))
    return GridSpec(ox, oz, resolution_m, rows, cols)


def navgrid_from_scene(
    scene: Geometry, config: NavGridConfig = NavGridConfig(), start: tuple[float, float] | None = None
) -> NavGrid:
    """Derive the navigable grid of ``scene`` (see the module docstring). ``start`` = world (x, z)."""
    res = config.resolution_m
    spec = grid_spec_for(scene, res, config.margin_m)
    if spec.rows * spec.cols > 40_000_000:
        raise ValueError(
            f"scene {scene.scene_id!r} spans {spec.cols * res:.0f} x {spec.rows * res:.0f} m: too large "
            f"for a {res} m grid; check the scale factor and --up axis"
        )
    fy = scene.floor_y
    # 1. floor: downward rays from just above the floor
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(scene.vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(scene.triangles, np.uint32)),
    )
    xs = spec.origin_x + (np.arange(spec.cols) + 0.5) * res
    zs = spec.origin_z + (np.arange(spec.rows) + 0.5) * res
    X, Z = np.meshgrid(xs, zs)
    y0 = fy + config.obstacle_min_height_m
    rays = np.zeros((spec.rows * spec.cols, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2] = X.ravel(), y0, Z.ravel()
    rays[:, 4] = -1.0
    hit = rc.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()
    ny = hit["primitive_normals"].numpy()[:, 1]
    hy = y0 - t
    floor = (np.isfinite(t) & (np.abs(hy - fy) <= config.floor_tolerance_m) & (ny > 0.5)).reshape(spec.shape)
    # 2. obstacles in the height band
    V = scene.vertices[scene.triangles].astype(np.float64)
    P = _band_points(V, fy + config.obstacle_min_height_m, fy + config.agent_height_m, res / 2)
    obstacle = np.zeros(spec.shape, bool)
    if len(P):
        r, c = spec.world_to_cell(P[:, 0], P[:, 2])
        ok = spec.in_bounds(r, c)
        obstacle[r[ok], c[ok]] = True
    free = floor & ~obstacle
    # 3. clearance
    dist = cv2.distanceTransform(np.pad(free, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    nav = free & (dist * res >= config.agent_radius_m + res / 2 - 1e-6)
    # 4. one component
    n, labels = cv2.connectedComponents(nav.astype(np.uint8), connectivity=4)
    if n > 1:
        keep = None
        if start is not None:
            sr, sc = spec.world_to_cell(*start)
            if spec.in_bounds(sr, sc) and labels[sr, sc] > 0:
                keep = labels[sr, sc]
            else:
                raise ValueError(
                    f"start point ({start[0]:.2f}, {start[1]:.2f}) is not navigable in scene "
                    f"{scene.scene_id!r}; choose a point on the floor away from obstacles"
                )
        if keep is None:
            counts = np.bincount(labels.ravel())
            counts[0] = 0
            keep = int(np.argmax(counts))
        nav = labels == keep
    return NavGrid(spec, floor, obstacle, nav, config, floor_y=fy)
