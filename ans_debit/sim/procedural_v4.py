"""Procedural scanned floor plans, generator ``v4``: scene id ``procedural:v4/<seed>``, the scenes a ROS map
becomes (v1, v2 and v3 stay as they were, byte for byte).

A robot's lidar map (a ROS map_server image) is not a clean plan: a wall is the line of pixels the scans hit,
one or two pixels thick and broken where a scan missed it, the inside of a thick wall is unknown, furniture
shows as its outline or as scattered points, and parts of rooms were never seen. ``meshio.load_ros_map``
extrudes such a map pixel by pixel, so its walls are ragged slabs, its clutter full-height pillars, and it
has no floor where the map is unknown (the Willow floor plan of docs/generalization.md). None of v1-v3 looks
like that, and the learned mapper trained on them marks little of such a scene. v4 makes maps of that kind
from v2's layouts and extrudes them with the loader's own code (``meshio.extrude_occupancy``):

1. a v2 interior (``procedural_v2.generate``, furnished) gives the true floor and obstacles on the navigable
   grid's 5 cm cells, pooled to the map's resolution (0.05 or 0.1 m);
2. the scan: obstacle pixels next to free floor are the lidar's hits, the inside of walls and furniture is
   unknown; a share of the hits is missed (the pixel reads free), free floor gets speckle (chair legs, noise:
   up to 0.4 points a m^2), a few blobs of floor were never seen (unknown: no floor there);
3. the extrusion, ``wall_height_m`` 2.2-3.0 m, with the loader's wallpaper, wood and plaster most of the time
   (60%) and v2's surface families otherwise, and flat light (ambient 0.4-0.65, a directional light of 0.3-0.6).

The scene keeps the layout's rooms (for the validity rule and the room labels), no objects, and no room
lights. Validity is v1's (``procedural.first_valid``: every room reachable); a failed attempt redraws the scan
and the layout from ``SeedSequence([SALT, seed, attempt])``.
"""

from __future__ import annotations

import cv2
import numpy as np

from . import procedural_v2
from . import textures as tx
from .meshio import extrude_occupancy
from .procedural import first_valid, scene_id_for
from .scene import Lighting, MeshBuilder, Scene

GENERATOR_VERSION = "v4"
SALT = 0x6D4F5C1
LOADER_SURFACES = 0.6
"""The share of v4 scenes with the ROS loader's own surfaces (wallpaper, wood, plaster)."""


def scan_params(rng: np.random.Generator) -> dict:
    """One map's scan parameters (module docstring, step 2)."""
    return {
        "miss": float(rng.uniform(0.0, 0.3)),
        "speckle_per_m2": float(rng.uniform(0.0, 0.4)),
        "unseen_blobs": int(rng.integers(0, 6)),
        "thicken": bool(rng.random() < 0.3),
    }


def scan_map(
    rng: np.random.Generator, floor: np.ndarray, obstacle: np.ndarray, cell_m: float, pool: int, params: dict
) -> tuple[np.ndarray, np.ndarray]:
    """(occupied, known) of a simulated lidar map of a grid's true ``floor`` and ``obstacle`` cells (``cell_m``
    across), pooled ``pool`` x ``pool``, with ``scan_params``' ``params``: ``miss`` (the share of hits the scan
    missed: they read free), ``speckle_per_m2`` (occupied points on free floor), ``unseen_blobs`` (discs of
    0.3-1.2 m radius of floor never seen: unknown) and ``thicken`` (walls two pixels thick where they are).
    Row and column axes are the grid's."""
    H, W = floor.shape
    Hp, Wp = -(-H // pool), -(-W // pool)

    def pooled(a: np.ndarray, mode: str) -> np.ndarray:
        p = np.zeros((Hp * pool, Wp * pool), bool)
        p[:H, :W] = a
        blocks = p.reshape(Hp, pool, Wp, pool)
        return blocks.any((1, 3)) if mode == "any" else blocks.mean((1, 3)) >= 0.5

    obst = pooled(obstacle, "any")
    free = pooled(floor & ~obstacle, "half") & ~obst
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    hits = obst & cv2.dilate(free.astype(np.uint8), cross).astype(bool)
    if params["thicken"]:  # a second pixel of wall behind the hit, where the wall is thick enough
        hits = hits | (obst & cv2.dilate(hits.astype(np.uint8), cross).astype(bool))
    missed = hits & (rng.random(hits.shape) < params["miss"])
    occupied = hits & ~missed
    seen_free = free | missed
    px_m = cell_m * pool
    speckle = seen_free & (rng.random(free.shape) < params["speckle_per_m2"] * px_m**2)
    occupied |= speckle
    seen_free &= ~speckle
    rows, cols = np.nonzero(seen_free)
    for _ in range(params["unseen_blobs"]):
        if not len(rows):
            break
        k = int(rng.integers(len(rows)))
        radius = max(1, int(round(rng.uniform(0.3, 1.2) / px_m)))
        blob = np.zeros(free.shape, np.uint8)
        cv2.circle(blob, (int(cols[k]), int(rows[k])), radius, 1, -1)
        seen_free &= ~blob.astype(bool)
    return occupied, seen_free | occupied


def build_apartment(seed: int, attempt: int = 0) -> Scene:
    """One attempt (no validity check): a v2 layout scanned and extruded (module docstring)."""
    rng = np.random.default_rng(np.random.SeedSequence([SALT, int(seed), int(attempt)]))
    layout_seed = int(rng.integers(0, 2**31 - 1))
    base = procedural_v2.generate(layout_seed)
    grid = base.navgrid
    pool = int(rng.choice([1, 2]))
    params = scan_params(rng)
    occupied, known = scan_map(rng, grid.floor, grid.obstacle, grid.spec.resolution_m, pool, params)
    res = grid.spec.resolution_m * pool
    # the map's rows grow with world Z (the grid's axes); the loader's (col, row) -> world is
    # X = ox + col * res, Z = -(oy + (H - row) * res), so oy = -(origin_z + H * res) keeps the grid's frame
    Hp = occupied.shape[0]
    ox = grid.spec.origin_x
    oy = -(grid.spec.origin_z + Hp * res)
    wall_h = float(rng.uniform(2.2, 3.0))
    b = MeshBuilder(rng)
    if rng.random() < LOADER_SURFACES:
        surfaces = ("wallpaper", "wood", "plaster")
        mats = (
            b.material("wall", tx.wallpaper(rng, 512), 3.0),
            b.material("floor", tx.wood(rng, 512), 4.0),
            b.material("ceiling", tx.plaster(rng, 256), 2.0),
        )
    else:
        wall = procedural_v2._family(rng, procedural_v2.WALL_FAMILIES)
        floor = procedural_v2._family(rng, procedural_v2.FLOOR_FAMILIES)
        surfaces = (wall, floor, "plaster")
        mats = (
            b.material("wall", procedural_v2.surface(rng, wall), float(rng.uniform(1.5, 5.0))),
            b.material("floor", procedural_v2.surface(rng, floor), float(rng.uniform(1.5, 5.0))),
            b.material("ceiling", tx.jitter(rng, tx.plaster(rng, 256)), 2.0),
        )
    extrude_occupancy(b, occupied, known, res, ox, oy, wall_h, mats)
    direction = (rng.uniform(-1, 1), rng.uniform(0.3, 1.0), rng.uniform(-1, 1))
    lighting = Lighting(
        ambient=float(rng.uniform(0.4, 0.65)),
        directional=tuple(float(v) for v in direction),
        directional_strength=float(rng.uniform(0.3, 0.6)),
    )
    scene = b.build(
        scene_id_for(seed, GENERATOR_VERSION),
        lighting,
        rooms=list(base.rooms),
        meta={
            "generator": GENERATOR_VERSION,
            "seed": int(seed),
            "attempt": int(attempt),
            "layout": scene_id_for(layout_seed, procedural_v2.GENERATOR_VERSION),
            "style": base.meta.get("style"),
            "wall_height_m": wall_h,
            "map_resolution_m": res,
            "surfaces": list(surfaces),
            **params,
        },
    )
    scene.floor_y = 0.0
    return scene


def generate(seed: int) -> Scene:
    """The scanned floor plan for ``seed``: the first attempt whose rooms are all reachable (v1's rule)."""
    return first_valid(build_apartment, seed, GENERATOR_VERSION)
