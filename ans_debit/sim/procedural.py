"""Procedural apartments, generator ``v1``: scene id ``procedural:v1/<seed>``.

Layout. 3 to 8 rooms (plus a corridor in most apartments) inside a rectangular footprint of about
40 to 150 m^2 of rooms. With a corridor, rooms line up on both of its sides (a room may be split into a
front and a back room); without one, the footprint is split recursively (BSP). Every room adjacent to
the corridor gets a door to it; the other rooms are connected by a random spanning tree of the room
adjacency graph, plus a few extra doors. Walls are 0.1 m thick, 2.5-3.0 m high; doorways 0.8-1.0 m
wide and 2.05 m high.

Furnishing. Each room gets a kind (living room, bedroom, kitchen, office, dining room, bathroom) that
picks its furniture: tables with legs and chairs, sofas, beds, shelves with books, cabinets, counters,
bathtubs, plants, floor lamps, rugs, and pictures on the walls; pieces keep doorways clear. Each room
draws its own floor, wall and furniture materials and its own light colour, so no two rooms look the
same.

Validity. The navigable grid is derived from the finished geometry (the same code as for imported
meshes); a layout where some room has less than 1 m^2 of floor reachable from the main component is
regenerated (attempt k draws from ``SeedSequence([GENERATOR_SALT, seed, k])``). Same seed, same scene,
on any machine.
"""

from __future__ import annotations

import math

import numpy as np

from . import textures as tx
from .furnishing import WALL_T, Door, Furnisher
from .scene import Lighting, MeshBuilder, Room, Scene, SceneObject, assign_room_lights

GENERATOR_VERSION = "v1"
GENERATOR_SALT = 0xA2D3B17
SCENE_PREFIX = f"procedural:{GENERATOR_VERSION}/"
DOOR_H = 2.05
MAX_ATTEMPTS = 12


VERSIONS = ("v1", "v2", "v3", "v4")
"""The generators of this build: ``v1`` (this module), ``v2`` (``procedural_v2``), ``v3`` (``procedural_v3``,
plain interiors) and ``v4`` (``procedural_v4``, scanned floor plans extruded as ROS maps); ``scenes.GENERATORS``
dispatches on a scene id's version."""


def scene_id_for(seed: int, version: str = GENERATOR_VERSION) -> str:
    return f"procedural:{version}/{int(seed)}"


def parse_scene_ref(scene_id: str) -> tuple[str, int] | None:
    """(generator version, seed) of a procedural scene id, or None if ``scene_id`` is not one. Raises on an
    unknown version or a bad seed."""
    if not scene_id.startswith("procedural:"):
        return None
    rest = scene_id[len("procedural:") :]
    version, _, seed = rest.partition("/")
    if version not in VERSIONS:
        raise ValueError(
            f"scene '{scene_id}': unknown procedural generator version '{version}'; "
            f"this build has {', '.join(VERSIONS)} (ids look like '{SCENE_PREFIX}123')"
        )
    if not seed.isdigit():
        raise ValueError(f"scene '{scene_id}': the seed must be a non-negative integer, e.g. '{SCENE_PREFIX}123'")
    return version, int(seed)


def parse_scene_id(scene_id: str) -> int | None:
    """The seed of a procedural scene id (any version), or None if ``scene_id`` is not one."""
    ref = parse_scene_ref(scene_id)
    return None if ref is None else ref[1]


def parse_seed_range(text: str) -> tuple[str, int, int] | None:
    """``procedural:vN/A-B`` or ``procedural:vN/S`` -> (version, first seed, last seed); None if ``text`` is not
    procedural; ``ValueError`` naming the fix for a malformed one."""
    if not text.startswith("procedural:"):
        return None
    version, _, seeds = text[len("procedural:") :].partition("/")
    lo, _, hi = seeds.partition("-")
    if version not in VERSIONS or not (lo.isdigit() and (not hi or hi.isdigit())) or (hi and int(hi) < int(lo)):
        raise ValueError(
            f"'{text}' is not a procedural scene or range; write procedural:<version>/<seed> or "
            f"procedural:<version>/<first>-<last> with a version of {', '.join(VERSIONS)}"
        )
    return version, int(lo), int(hi or lo)


def expand_seed_range(text: str) -> list[str] | None:
    """The scene ids ``parse_seed_range(text)`` stands for, in order; None if ``text`` is not procedural."""
    rng = parse_seed_range(text)
    if rng is None:
        return None
    version, lo, hi = rng
    return [scene_id_for(k, version) for k in range(lo, hi + 1)]


# ----------------------------------------------------------------------------------------------- layout
def _split_row(rng, lo: float, hi: float, n: int, min_w: float) -> list[float]:
    """Cut [lo, hi] into n pieces at least min_w wide, with random proportions."""
    total = hi - lo
    w = rng.uniform(0.7, 1.3, n)
    w = w / w.sum() * total
    w = np.maximum(w, min_w)
    w = w / w.sum() * total
    return list(lo + np.concatenate([[0], np.cumsum(w)]))


def _layout(rng) -> tuple[list[tuple[float, float, float, float]], int | None]:
    """Room rectangles (x0, z0, x1, z1) and the index of the corridor (or None)."""
    n = int(rng.integers(3, 9))
    area = float(np.clip(n * rng.uniform(11.0, 19.0), 40.0, 150.0))
    use_corridor = n >= 4 or rng.random() < 0.4
    if use_corridor:
        cw = rng.uniform(1.1, 1.5)
        n_a = n // 2 + int(rng.integers(0, 2)) if n > 3 else 2
        n_a = min(n_a, n - 1)
        n_b = n - n_a
        # rooms on each side in a row; a side may hold one split (front/back) room pair
        split_a = n_a >= 3 and rng.random() < 0.5
        split_b = n_b >= 3 and rng.random() < 0.5
        cols_a, cols_b = n_a - int(split_a), n_b - int(split_b)
        L = math.sqrt(area * rng.uniform(1.3, 2.2))  # length along X
        L = max(L, 2.6 * max(cols_a, cols_b))
        depth = area / L
        da = depth * rng.uniform(0.42, 0.58)
        db = depth - da
        da, db = max(da, 2.6), max(db, 2.6)
        rects: list[tuple[float, float, float, float]] = []
        z_c0, z_c1 = da, da + cw
        for z0, z1, cols, split in ((0.0, da, cols_a, split_a), (z_c1, z_c1 + db, cols_b, split_b)):
            xs = _split_row(rng, 0.0, L, cols, 2.4)
            sj = int(rng.integers(0, cols)) if split else -1
            for j in range(cols):
                x0, x1 = xs[j], xs[j + 1]
                if j == sj and (z1 - z0) >= 4.8:
                    zm = z0 + (z1 - z0) * rng.uniform(0.42, 0.58)
                    rects += [(x0, z0, x1, zm), (x0, zm, x1, z1)]
                elif j == sj:  # too shallow: split across X instead (two rooms both touching the corridor)
                    xm = x0 + (x1 - x0) / 2
                    rects += [(x0, z0, xm, z1), (xm, z0, x1, z1)]
                else:
                    rects.append((x0, z0, x1, z1))
        rects.append((0.0, z_c0, L, z_c1))
        return rects, len(rects) - 1
    # BSP without a corridor
    W = math.sqrt(area * rng.uniform(1.0, 1.6))
    D = area / W
    leaves = [(0.0, 0.0, W, D)]
    while len(leaves) < n:
        leaves.sort(key=lambda r: -(r[2] - r[0]) * (r[3] - r[1]))
        x0, z0, x1, z1 = leaves.pop(0)
        if (x1 - x0) >= (z1 - z0):
            m = x0 + (x1 - x0) * rng.uniform(0.38, 0.62)
            leaves += [(x0, z0, m, z1), (m, z0, x1, z1)]
        else:
            m = z0 + (z1 - z0) * rng.uniform(0.38, 0.62)
            leaves += [(x0, z0, x1, m), (x0, m, x1, z1)]
    return leaves, None


def _shared_edge(a, b, eps=1e-6):
    """(axis, coord, lo, hi) of the wall two rectangles share, or None."""
    ax0, az0, ax1, az1 = a
    bx0, bz0, bx1, bz1 = b
    for c in ((ax1, bx0), (ax0, bx1)):
        if abs(c[0] - c[1]) < eps:
            lo, hi = max(az0, bz0), min(az1, bz1)
            if hi - lo > eps:
                return ("z", c[0], lo, hi)
    for c in ((az1, bz0), (az0, bz1)):
        if abs(c[0] - c[1]) < eps:
            lo, hi = max(ax0, bx0), min(ax1, bx1)
            if hi - lo > eps:
                return ("x", c[0], lo, hi)
    return None


def _doors(rng, rects, corridor) -> list[Door]:
    n = len(rects)
    edges = {}
    for i in range(n):
        for j in range(i + 1, n):
            e = _shared_edge(rects[i], rects[j])
            if e is not None and e[3] - e[2] >= 1.6:
                edges[(i, j)] = e
    chosen: set[tuple[int, int]] = set()
    if corridor is not None:
        chosen |= {k for k in edges if corridor in k}
    # spanning tree over the rest (random order union-find), then a few extra doors
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in chosen:
        parent[find(i)] = find(j)
    keys = list(edges)
    order = rng.permutation(len(keys))
    for k in order:
        i, j = keys[k]
        if find(i) != find(j):
            parent[find(i)] = find(j)
            chosen.add((i, j))
    for k in order:
        if keys[k] not in chosen and rng.random() < 0.2:
            chosen.add(keys[k])
    doors = []
    for key in sorted(chosen):
        axis, coord, lo, hi = edges[key]
        w = rng.uniform(0.8, 1.0)
        c = rng.uniform(lo + 0.3 + w / 2, hi - 0.3 - w / 2)
        doors.append(Door(axis, coord, c, w, key))
    return doors


def _walls(rects, doors):
    """Wall pieces: list of (axis, coord, lo, hi) with door gaps cut out, and the lintels over doors."""
    lines: dict[tuple[str, float], list[list[float]]] = {}
    for x0, z0, x1, z1 in rects:
        for axis, coord, lo, hi in (("x", z0, x0, x1), ("x", z1, x0, x1), ("z", x0, z0, z1), ("z", x1, z0, z1)):
            key = (axis, round(coord, 6))
            lines.setdefault(key, []).append([lo, hi])
    pieces = []
    for (axis, coord), ivs in lines.items():
        ivs.sort()
        merged = [ivs[0][:]]
        for lo, hi in ivs[1:]:
            if lo <= merged[-1][1] + 1e-6:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        gaps = sorted(
            (d.center - d.width / 2, d.center + d.width / 2)
            for d in doors
            if d.axis == axis and abs(d.coord - coord) < 1e-6
        )
        for lo, hi in merged:
            cur = lo - WALL_T / 2
            end = hi + WALL_T / 2
            for g0, g1 in gaps:
                if g1 <= cur or g0 >= end:
                    continue
                pieces.append((axis, coord, cur, g0))
                cur = g1
            pieces.append((axis, coord, cur, end))
    return pieces


# ------------------------------------------------------------------------------------------ furnishing
ROOM_KINDS = ("living", "bedroom", "kitchen", "office", "dining", "bathroom")

FURNITURE = {
    "living": ["sofa", "table", "shelf", "plant", "lamp", "rug", "cabinet", "plant"],
    "bedroom": ["bed", "cabinet", "shelf", "plant", "lamp", "rug"],
    "kitchen": ["counter", "table", "cabinet", "plant", "shelf"],
    "office": ["desk", "shelf", "shelf", "cabinet", "plant", "lamp"],
    "dining": ["table", "cabinet", "shelf", "plant", "plant", "rug"],
    "bathroom": ["bathtub", "cabinet", "plant"],
    "corridor": ["plant", "cabinet", "shelf"],
}


# --------------------------------------------------------------------------------------------- scene
def _scene_materials(b: MeshBuilder, rng) -> dict:
    m = {}
    m["ceiling"] = b.material("ceiling", tx.plaster(rng, 256), 2.0)
    m["metal"] = b.material("metal", tx.solid(rng, 64, color=tx.random_color(rng, sat=(0, 0.15), val=(0.2, 0.8))), 0.5)
    m["frame"] = b.material("frame", tx.solid(rng, 64, color=tx.random_color(rng, sat=(0, 0.3), val=(0.05, 0.4))), 0.5)
    m["ceramic"] = b.material("ceramic", tx.tiles(rng, 256, n=8), 0.6)
    m["pot"] = b.material(
        "pot", tx.solid(rng, 64, color=tx.random_color(rng, hue=(0.0, 0.1), val=(0.3, 0.7)), noise=0.3), 0.4
    )
    m["leaves"] = b.material("leaves", tx.leaves(rng, 256), 0.6)
    m["shade"] = b.material("shade", tx.fabric(rng, 128), 0.5)
    return m


def _room_materials(b: MeshBuilder, rng, kind: str, base: dict) -> dict:
    m = dict(base)
    if kind in ("kitchen", "bathroom"):
        m["floor"] = b.material(f"{kind}-floor", tx.tiles(rng, 512), rng.uniform(2.0, 3.5))
    elif kind in ("bedroom", "office") and rng.random() < 0.6:
        m["floor"] = b.material(f"{kind}-floor", tx.carpet(rng, 512), rng.uniform(3.0, 5.0))
    else:
        m["floor"] = b.material(
            f"{kind}-floor", tx.wood(rng, 512, planks=int(rng.integers(4, 9))), rng.uniform(3.0, 5.0)
        )
    m["wall"] = b.material(f"{kind}-wall", tx.wallpaper(rng, 512), rng.uniform(3.0, 5.0))
    m["wood"] = b.material(f"{kind}-wood", tx.wood(rng, 256, planks=int(rng.integers(2, 5))), rng.uniform(0.8, 1.5))
    m["fabric"] = b.material(f"{kind}-fabric", tx.fabric(rng, 256), rng.uniform(0.6, 1.2))
    m["sheet"] = b.material(f"{kind}-sheet", tx.fabric(rng, 256), 1.0)
    m["accent"] = b.material(f"{kind}-accent", tx.solid(rng, 128, noise=0.25), 1.0)
    m["top"] = b.material(f"{kind}-top", tx.wallpaper(rng, 256), 1.0)
    m["books"] = b.material(f"{kind}-books", tx.books(rng, 256), 1.0)
    m["rug"] = b.material(f"{kind}-rug", tx.carpet(rng, 256), rng.uniform(1.0, 2.0))
    return m


def _light_color(rng) -> np.ndarray:
    temp = rng.uniform(-1, 1)  # warm (-1) to cool (+1)
    c = np.array([1.0 - 0.12 * temp, 0.97, 1.0 + 0.12 * temp]) * rng.uniform(0.85, 1.15)
    tint = tx.random_color(rng, sat=(0.0, 0.12), val=(1.0, 1.0))
    return (c * tint).astype(np.float32)


def build_apartment(seed: int, attempt: int = 0) -> Scene:
    """One generation attempt (no validity check): see ``generate``."""
    rng = np.random.default_rng(np.random.SeedSequence([GENERATOR_SALT, int(seed), int(attempt)]))
    rects, corridor = _layout(rng)
    doors = _doors(rng, rects, corridor)
    wall_h = float(rng.uniform(2.5, 3.0))
    b = MeshBuilder(rng)
    base = _scene_materials(b, rng)
    kinds = []
    order = list(rng.permutation(ROOM_KINDS))
    for i in range(len(rects)):
        if i == corridor:
            kinds.append("corridor")
        else:
            kinds.append(
                str(order[len([k for k in kinds if k != "corridor"]) % len(order)])
                if i < 6
                else str(rng.choice(["bedroom", "office", "living", "dining"]))
            )
    rooms = [Room(i, kinds[i], tuple(map(float, r))) for i, r in enumerate(rects)]
    room_mats = [_room_materials(b, rng, r.kind, base) for r in rooms]
    # floors and ceilings
    for r, m in zip(rooms, room_mats):
        x0, z0, x1, z1 = r.rect
        b.box((x0 - WALL_T / 2, -0.05, z0 - WALL_T / 2), (x1 + WALL_T / 2, 0.0, z1 + WALL_T / 2), m["floor"])
        b.box(
            (x0 - WALL_T / 2, wall_h, z0 - WALL_T / 2), (x1 + WALL_T / 2, wall_h + 0.05, z1 + WALL_T / 2), m["ceiling"]
        )
    # walls: each piece is split into one box per room side so that each side gets that room's material
    for axis, coord, lo, hi in _walls(rects, doors):
        if hi - lo <= 1e-6:
            continue
        for side in (-1, 1):
            probe = (lo + hi) / 2
            px, pz = (probe, coord + side * 0.2) if axis == "x" else (coord + side * 0.2, probe)
            owner = next((r for r in rooms if r.contains(px, pz)), None)
            mat = room_mats[owner.index]["wall"] if owner is not None else room_mats[0]["wall"]
            t0, t1 = (0.0, WALL_T / 2) if side > 0 else (-WALL_T / 2, 0.0)
            if axis == "x":
                b.box((lo, 0.0, coord + t0), (hi, wall_h, coord + t1), mat)
            else:
                b.box((coord + t0, 0.0, lo), (coord + t1, wall_h, hi), mat)
    for d in doors:  # lintels over doorways
        g0, g1 = d.center - d.width / 2, d.center + d.width / 2
        mat = room_mats[d.rooms[0]]["wall"]
        if d.axis == "x":
            b.box((g0, DOOR_H, d.coord - WALL_T / 2), (g1, wall_h, d.coord + WALL_T / 2), mat)
        else:
            b.box((d.coord - WALL_T / 2, DOOR_H, g0), (d.coord + WALL_T / 2, wall_h, g1), mat)
    objects: list[SceneObject] = []
    for r, m in zip(rooms, room_mats):
        f = Furnisher(b, rng, m, r, doors, objects, wall_h)
        items = FURNITURE[r.kind]
        n_items = len(items) if r.kind != "corridor" else int(rng.integers(1, 3))
        for kind in items[:n_items]:
            f.add(kind)
        f.pictures(int(rng.integers(1, 4)) if r.kind != "corridor" else int(rng.integers(1, 3)))
    lights = Lighting(
        positions=np.array(
            [[(r.rect[0] + r.rect[2]) / 2, wall_h - 0.3, (r.rect[1] + r.rect[3]) / 2] for r in rooms], np.float32
        ),
        colors=np.stack([_light_color(rng) for _ in rooms]),
        ambient=float(rng.uniform(0.3, 0.4)),
    )
    scene = b.build(
        scene_id_for(seed),
        lights,
        rooms=rooms,
        objects=objects,
        meta={
            "generator": GENERATOR_VERSION,
            "seed": int(seed),
            "attempt": int(attempt),
            "wall_height_m": wall_h,
            "doors": [d.__dict__ for d in doors],
            "corridor": corridor,
        },
    )
    scene.tri_light = assign_room_lights(scene.vertices, scene.triangles, rooms)
    return scene


def generate(seed: int) -> Scene:
    """The apartment for ``seed``: the first attempt whose rooms are all reachable (see module docstring)."""
    return first_valid(build_apartment, seed, GENERATOR_VERSION)


def first_valid(build, seed: int, version: str) -> Scene:
    """``build(seed, attempt)`` for attempt 0, 1, ... until every room is reachable (``rooms_reachable``): the
    rule of every generator version; its navigable grid is attached."""
    from .navgrid import NavGridConfig, navgrid_from_scene

    if int(seed) < 0:
        raise ValueError(f"procedural seed {seed} is negative; use a non-negative integer")
    last = None
    for attempt in range(MAX_ATTEMPTS):
        scene = build(seed, attempt)
        grid = navgrid_from_scene(scene, NavGridConfig())
        if rooms_reachable(scene, grid):
            scene.attach_navgrid(grid)
            return scene
        last = scene
    raise RuntimeError(
        f"procedural:{version}/{seed}: no valid layout in {MAX_ATTEMPTS} attempts "
        f"(last attempt {last.meta['attempt']}); this is a generator bug, please report the seed"
    )


def rooms_reachable(scene: Scene, grid, min_area_m2: float = 1.0) -> bool:
    """True if every room holds at least ``min_area_m2`` of floor in the grid's navigable component."""
    cell_area = grid.spec.resolution_m**2
    rows, cols = np.nonzero(grid.navigable)
    x, z = grid.spec.cell_to_world(rows, cols)
    for r in scene.rooms:
        x0, z0, x1, z1 = r.rect
        n = np.count_nonzero((x > x0) & (x < x1) & (z > z0) & (z < z1))
        if n * cell_area < min_area_m2:
            return False
    return True
