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
from dataclasses import dataclass

import numpy as np

from . import textures as tx
from .scene import Lighting, MeshBuilder, Room, Scene, SceneObject, assign_room_lights

GENERATOR_VERSION = "v1"
GENERATOR_SALT = 0xA2D3B17
SCENE_PREFIX = f"procedural:{GENERATOR_VERSION}/"
WALL_T = 0.10
DOOR_H = 2.05
MAX_ATTEMPTS = 12


VERSIONS = ("v1", "v2")
"""The generators of this build: ``v1`` (this module) and ``v2`` (``procedural_v2``); ``scenes.GENERATORS``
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


@dataclass
class Door:
    axis: str  # "x": the wall runs along X at z = coord; "z": runs along Z at x = coord
    coord: float
    center: float
    width: float
    rooms: tuple[int, int]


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


class _Furnisher:
    """Places pieces in one room. Local piece frame: x along the wall, z out of the wall (0 = wall side),
    y up. Mapped to the world by the wall's frame; all boxes stay axis-aligned."""

    def __init__(
        self, b: MeshBuilder, rng, mats: dict, room: Room, doors: list[Door], objects: list[SceneObject], wall_h: float
    ):
        self.b, self.rng, self.mats, self.room, self.objects = b, rng, mats, room, objects
        self.wall_h = wall_h
        x0, z0, x1, z1 = room.rect
        h = WALL_T / 2
        self.inner = (x0 + h, z0 + h, x1 - h, z1 - h)
        self.taken: list[tuple[float, float, float, float]] = []
        for d in doors:  # keep 1.0 m in front of and behind every door clear
            if room.index not in d.rooms:
                continue
            a0, a1 = d.center - d.width / 2 - 0.25, d.center + d.width / 2 + 0.25
            if d.axis == "x":
                self.taken.append((a0, d.coord - 1.0, a1, d.coord + 1.0))
            else:
                self.taken.append((d.coord - 1.0, a0, d.coord + 1.0, a1))
        self.doors = [d for d in doors if room.index in d.rooms]

    def _free(self, fp, margin=0.45) -> bool:
        x0, z0, x1, z1 = fp
        ix0, iz0, ix1, iz1 = self.inner
        if x0 < ix0 - 1e-6 or z0 < iz0 - 1e-6 or x1 > ix1 + 1e-6 or z1 > iz1 + 1e-6:
            return False
        for a0, b0, a1, b1 in self.taken:
            if x0 < a1 + margin and x1 > a0 - margin and z0 < b1 + margin and z1 > b0 - margin:
                return False
        return True

    def _wall_frame(self, side: str, along: float):
        """Origin and axes (ex, ez) in world XZ for a wall side at parameter ``along`` (metres)."""
        ix0, iz0, ix1, iz1 = self.inner
        if side == "N":
            return np.array([ix0 + along, iz0]), np.array([1.0, 0.0]), np.array([0.0, 1.0])
        if side == "S":
            return np.array([ix0 + along, iz1]), np.array([1.0, 0.0]), np.array([0.0, -1.0])
        if side == "W":
            return np.array([ix0, iz0 + along]), np.array([0.0, 1.0]), np.array([1.0, 0.0])
        return np.array([ix1, iz0 + along]), np.array([0.0, 1.0]), np.array([-1.0, 0.0])

    def _wall_len(self, side):
        ix0, iz0, ix1, iz1 = self.inner
        return (ix1 - ix0) if side in "NS" else (iz1 - iz0)

    @staticmethod
    def _to_world(o, ex, ez, lo, hi):
        """Local box (x, y, z) lo/hi -> world lo/hi (axis-aligned)."""
        cs = []
        for lx in (lo[0], hi[0]):
            for lz in (lo[2], hi[2]):
                cs.append(o + lx * ex + lz * ez)
        cs = np.array(cs)
        return (cs[:, 0].min(), lo[1], cs[:, 1].min()), (cs[:, 0].max(), hi[1], cs[:, 1].max())

    def place(self, kind: str, w: float, d: float, mode: str):
        """Find a spot: returns (origin, ex, ez, footprint) or None. mode 'wall' or 'free'."""
        rng = self.rng
        ix0, iz0, ix1, iz1 = self.inner
        for _ in range(40):
            if mode == "wall":
                side = str(rng.choice(list("NSWE")))
                wl = self._wall_len(side)
                if wl < w + 0.1:
                    continue
                along = rng.uniform(w / 2 + 0.05, wl - w / 2 - 0.05)
                o, ex, ez = self._wall_frame(side, along)
                o = o + ez * 0.01
            else:
                if (ix1 - ix0) < w + 1.2 or (iz1 - iz0) < d + 1.2:
                    return None
                cx = rng.uniform(ix0 + 0.6 + w / 2, ix1 - 0.6 - w / 2)
                cz = rng.uniform(iz0 + 0.6 + d / 2, iz1 - 0.6 - d / 2)
                o, ex, ez = np.array([cx, cz - d / 2]), np.array([1.0, 0.0]), np.array([0.0, 1.0])
            lo, hi = self._to_world(o, ex, ez, (-w / 2, 0, 0), (w / 2, 1, d))
            fp = (lo[0], lo[2], hi[0], hi[2])
            if self._free(fp, margin=0.05 if kind in ("plant", "lamp") else 0.5):
                return o, ex, ez, fp
        return None

    def add(self, kind: str) -> None:
        rng, m = self.rng, self.mats
        spec = {
            "sofa": (rng.uniform(1.6, 2.2), rng.uniform(0.85, 0.95), "wall"),
            "bed": (rng.uniform(1.4, 1.8), rng.uniform(1.9, 2.1), "wall"),
            "shelf": (rng.uniform(0.8, 1.6), rng.uniform(0.3, 0.4), "wall"),
            "cabinet": (rng.uniform(0.6, 1.4), rng.uniform(0.45, 0.6), "wall"),
            "counter": (rng.uniform(1.8, 3.0), 0.6, "wall"),
            "bathtub": (rng.uniform(1.5, 1.7), rng.uniform(0.7, 0.8), "wall"),
            "desk": (rng.uniform(1.1, 1.5), rng.uniform(0.6, 0.75), "wall"),
            "table": (rng.uniform(0.9, 1.6), rng.uniform(0.7, 1.0), "free"),
            "plant": (0.5, 0.5, "wall" if rng.random() < 0.7 else "free"),
            "lamp": (0.4, 0.4, "wall"),
            "rug": (rng.uniform(1.2, 2.2), rng.uniform(0.8, 1.6), "free"),
        }[kind]
        w, d, mode = spec
        if kind == "rug":  # flat, below the obstacle band: may lie anywhere free
            ix0, iz0, ix1, iz1 = self.inner
            if ix1 - ix0 < w + 0.4 or iz1 - iz0 < d + 0.4:
                return
            cx, cz = (
                rng.uniform(ix0 + 0.2 + w / 2, ix1 - 0.2 - w / 2),
                rng.uniform(iz0 + 0.2 + d / 2, iz1 - 0.2 - d / 2),
            )
            self.b.box((cx - w / 2, 0.0, cz - d / 2), (cx + w / 2, 0.012, cz + d / 2), m["rug"], skip_bottom=True)
            return
        spot = self.place(kind, w, d, mode)
        if spot is None:
            return
        o, ex, ez, fp = spot
        self.taken.append(fp)
        boxes: list[tuple[tuple, tuple, int]] = []
        cyl: list[tuple] = []
        sph: list[tuple] = []
        wood, fab, metal, accent = m["wood"], m["fabric"], m["metal"], m["accent"]
        hw = w / 2
        if kind == "sofa":
            boxes += [
                ((-hw, 0, 0), (hw, 0.42, d), fab),
                ((-hw, 0, 0), (hw, 0.85, 0.2), fab),
                ((-hw, 0, 0), (-hw + 0.16, 0.62, d), fab),
                ((hw - 0.16, 0, 0), (hw, 0.62, d), fab),
            ]
        elif kind == "bed":
            boxes += [
                ((-hw, 0, 0), (hw, 0.3, d), wood),
                ((-hw + 0.03, 0.3, 0.05), (hw - 0.03, 0.52, d - 0.03), m["sheet"]),
                ((-hw, 0, 0), (hw, 1.0, 0.06), wood),
                ((-hw + 0.15, 0.52, 0.1), (hw - 0.15, 0.64, 0.5), fab),
            ]
        elif kind in ("shelf",):
            h = rng.uniform(1.6, 2.1)
            boxes += [
                ((-hw, 0, 0), (-hw + 0.03, h, d), wood),
                ((hw - 0.03, 0, 0), (hw, h, d), wood),
                ((-hw, 0, 0), (hw, h, 0.02), m["books"]),
            ]
            for k in range(5):
                y = 0.05 + k * (h - 0.08) / 4
                boxes.append(((-hw, y, 0), (hw, y + 0.025, d), wood))
        elif kind == "cabinet":
            h = rng.uniform(0.8, 1.0) if rng.random() < 0.7 else rng.uniform(1.6, 1.9)
            boxes += [
                ((-hw, 0, 0), (hw, h, d), wood),
                ((-hw + 0.03, 0.08, d), (-0.01, h - 0.04, d + 0.015), accent),
                ((0.01, 0.08, d), (hw - 0.03, h - 0.04, d + 0.015), accent),
                ((-0.06, h * 0.6, d + 0.015), (-0.03, h * 0.6 + 0.12, d + 0.035), metal),
                ((0.03, h * 0.6, d + 0.015), (0.06, h * 0.6 + 0.12, d + 0.035), metal),
            ]
        elif kind == "counter":
            boxes += [
                ((-hw, 0, 0), (hw, 0.86, d), accent),
                ((-hw, 0.86, 0), (hw, 0.9, d + 0.02), m["top"]),
                ((-hw, 1.45, 0), (hw, 2.1, 0.35), wood),
            ]
        elif kind == "bathtub":
            boxes += [((-hw, 0, 0), (hw, 0.55, d), m["ceramic"])]
        elif kind in ("table", "desk"):
            h = 0.74
            top = m["top"] if kind == "desk" else wood
            boxes.append(((-hw, h - 0.04, 0), (hw, h, d), top))
            for lx in (-hw + 0.03, hw - 0.08):
                for lz in (0.03, d - 0.08):
                    boxes.append(((lx, 0, lz), (lx + 0.05, h - 0.04, lz + 0.05), metal if kind == "desk" else wood))
            n_ch = int(rng.integers(1, 3)) if kind == "desk" else int(rng.integers(2, 5))
            for k in range(n_ch):  # chairs: seat, legs, backrest, in front of / beside the table
                cx = -hw + (k + 0.5) * w / n_ch if kind == "desk" or k < 2 else 0.0
                front = kind == "desk" or k % 2 == 0
                cz0 = d + 0.05 if front else -0.5
                if kind == "table" and k >= 2:
                    cz0 = d + 0.05 if k == 2 else -0.5
                    cx = -hw / 2 if k == 2 else hw / 2
                sw = 0.42
                s0, s1 = (cx - sw / 2, cz0), (cx + sw / 2, cz0 + sw)
                boxes.append(((s0[0], 0.43, s0[1]), (s1[0], 0.47, s1[1]), fab))
                for lx in (s0[0], s1[0] - 0.04):
                    for lz in (s0[1], s1[1] - 0.04):
                        boxes.append(((lx, 0, lz), (lx + 0.04, 0.43, lz + 0.04), metal))
                bz = s1[1] - 0.04 if front else s0[1]
                boxes.append(((s0[0], 0.47, bz), (s1[0], 0.9, bz + 0.04), wood))
            lo, hi = self._to_world(o, ex, ez, (-hw, 0, -0.5), (hw, 1, d + 0.5))
            self.taken[-1] = (lo[0], lo[2], hi[0], hi[2])
        elif kind == "plant":
            r = rng.uniform(0.14, 0.22)
            ph = rng.uniform(0.3, 0.45)
            cyl.append(((0.0, 0.0, 0.25), r, ph, m["pot"]))
            rr = rng.uniform(0.28, 0.42)
            sph.append(((0.0, ph + rr * 0.8, 0.25), rr, m["leaves"]))
            if rng.random() < 0.5:
                sph.append(((0.05, ph + rr * 1.7, 0.22), rr * 0.7, m["leaves"]))
        elif kind == "lamp":
            cyl.append(((0.0, 0.0, 0.2), 0.16, 0.03, metal))
            cyl.append(((0.0, 0.03, 0.2), 0.02, 1.45, metal))
            cyl.append(((0.0, 1.45, 0.2), 0.2, 0.3, m["shade"]))
        self.b.current_object = len(self.objects)
        lo_all, hi_all = np.full(3, np.inf), np.full(3, -np.inf)
        for lo, hi, mat in boxes:
            wlo, whi = self._to_world(o, ex, ez, lo, hi)
            self.b.box(wlo, whi, mat)
            lo_all, hi_all = np.minimum(lo_all, wlo), np.maximum(hi_all, whi)
        for (lx, ly, lz), r, h, mat in cyl:
            p = o + lx * ex + lz * ez
            self.b.cylinder((p[0], ly, p[1]), r, h, mat)
            lo_all = np.minimum(lo_all, (p[0] - r, ly, p[1] - r))
            hi_all = np.maximum(hi_all, (p[0] + r, ly + h, p[1] + r))
        for (lx, ly, lz), r, mat in sph:
            p = o + lx * ex + lz * ez
            self.b.sphere((p[0], ly, p[1]), r, mat)
            lo_all = np.minimum(lo_all, (p[0] - r, ly - r, p[1] - r))
            hi_all = np.maximum(hi_all, (p[0] + r, ly + r, p[1] + r))
        self.b.current_object = -1
        self.objects.append(
            SceneObject(len(self.objects), kind, self.room.index, tuple(map(float, lo_all)), tuple(map(float, hi_all)))
        )

    def pictures(self, n: int) -> None:
        rng = self.rng
        for _ in range(n):
            pw, ph = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.9)
            yc = rng.uniform(1.35, min(1.75, self.wall_h - ph / 2 - 0.2))
            for _try in range(20):
                side = str(rng.choice(list("NSWE")))
                wl = self._wall_len(side)
                if wl < pw + 0.4:
                    continue
                along = rng.uniform(pw / 2 + 0.2, wl - pw / 2 - 0.2)
                o, ex, ez = self._wall_frame(side, along)
                # not over a door
                p = o
                near_door = False
                for d in self.doors:
                    c = np.array([d.center, d.coord]) if d.axis == "x" else np.array([d.coord, d.center])
                    if np.abs(p - c).max() < d.width / 2 + pw / 2 + 0.1:
                        near_door = True
                if near_door:
                    continue
                tex = self.b.material(f"poster{len(self.b.materials)}", tx.poster(rng, 160, int(160 * pw / ph)), 1.0)
                lo, hi = self._to_world(
                    o, ex, ez, (-pw / 2 - 0.03, yc - ph / 2 - 0.03, 0.0), (pw / 2 + 0.03, yc + ph / 2 + 0.03, 0.025)
                )
                self.b.current_object = len(self.objects)
                self.b.box(lo, hi, self.mats["frame"])
                # the picture: a quad 1 mm in front of the frame, corners CCW seen from the room
                f = o + ez * 0.026
                a = f - ex * pw / 2
                c = f + ex * pw / 2
                right = np.cross(-np.array([ez[0], 0, ez[1]]), [0, 1, 0])
                if np.dot(right, [ex[0], 0, ex[1]]) < 0:
                    a, c = c, a
                y0, y1 = yc - ph / 2, yc + ph / 2
                self.b.quad((a[0], y0, a[1]), (c[0], y0, c[1]), (c[0], y1, c[1]), (a[0], y1, a[1]), tex)
                self.b.current_object = -1
                self.objects.append(
                    SceneObject(
                        len(self.objects), "picture", self.room.index, tuple(map(float, lo)), tuple(map(float, hi))
                    )
                )
                break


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
        f = _Furnisher(b, rng, m, r, doors, objects, wall_h)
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
