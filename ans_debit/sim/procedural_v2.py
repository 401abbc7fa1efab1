"""Procedural interiors, generator ``v2``: scene id ``procedural:v2/<seed>``, a training world that covers more of
what real interiors look like than ``v1`` (which stays as it was, byte for byte).

What v2 adds to v1's apartments (``procedural``), each drawn per scene or per room:

- **Layouts** (``STYLES``): v1's apartments; *open plans*, where walls between neighbouring rooms are opened
  over most of their length (rooms that are not rectangles: L, T and U shapes, wide passages without lintels);
  *offices*, a long corridor with many narrow rooms on both sides; *halls*, one or two large rooms with
  free-standing partitions, pillars and many desks. Ceilings 2.3-3.6 m.
- **Surfaces** (``sim.textures``): walls painted flat (most often), wallpaper, concrete, brick, stone,
  photographic-looking noise (the look of a scan's baked texture); floors of planks, parquet, tiles, carpet,
  concrete, vinyl, stone, noise; each texture's brightness and tint jittered.
- **On the walls**: pictures, windows (a bright outside behind a frame and sill), door leaves opened against
  the wall beside doorways, closed doors that lead nowhere, whiteboards, radiators.
- **Clutter**: chairs on legs away from tables, stools, stacks of boxes, bins, coat racks and poles (thin
  structures), desks with monitors, besides v1's furniture.
- **Light**: ambient 0.12-0.5, per-room light strength 0.25-1.6 (dim rooms), fall-off and the directional
  light's strength and direction drawn per scene.

Camera jitter and image noise belong to the renders, not the world: ``sim.augment`` (used by the trainers).

Validity is v1's: the navigable grid from the finished geometry, every room reachable (``rooms_reachable``), a
failed attempt redrawn from ``SeedSequence([GENERATOR_SALT, seed, attempt])``.
"""

from __future__ import annotations

import math

import numpy as np

from . import textures as tx
from .furnishing import Furnisher
from .procedural import (
    DOOR_H,
    FURNITURE,
    ROOM_KINDS,
    WALL_T,
    Door,
    _doors,
    _layout,
    _light_color,
    _shared_edge,
    _split_row,
    _walls,
    first_valid,
    scene_id_for,
)
from .scene import Lighting, MeshBuilder, Room, Scene, SceneObject, assign_room_lights

GENERATOR_VERSION = "v2"
GENERATOR_SALT = 0x5C2E91D
STYLES = {"apartment": 0.35, "open": 0.25, "office": 0.25, "hall": 0.15}
"""Layout styles and their odds (module docstring)."""

EXTRA = {
    "living": ["chair", "boxes", "bin"],
    "bedroom": ["chair", "boxes"],
    "kitchen": ["stool", "stool", "bin"],
    "office": ["desk", "chair", "boxes", "coatrack", "bin"],
    "dining": ["chair", "chair"],
    "bathroom": ["bin"],
    "corridor": ["boxes", "coatrack", "pole", "bin"],
    "hall": ["desk", "desk", "desk", "chair", "chair", "boxes", "boxes", "bin", "pole", "shelf", "cabinet", "plant"],
}
"""v2's clutter, placed after each room's v1 furniture."""


# ------------------------------------------------------------------------------------------ layouts
def _office_layout(rng) -> tuple[list, int]:
    """A corridor 1.4-2.2 m wide along X with 3-7 narrow rooms (2.0-3.2 m) on each side."""
    cw = rng.uniform(1.4, 2.2)
    n_a, n_b = int(rng.integers(3, 8)), int(rng.integers(3, 8))
    L = max(n_a, n_b) * rng.uniform(2.4, 3.4)
    da, db = rng.uniform(2.8, 4.5), rng.uniform(2.8, 4.5)
    rects = []
    for z0, z1, n in ((0.0, da, n_a), (da + cw, da + cw + db, n_b)):
        xs = _split_row(rng, 0.0, L, n, 2.0)
        rects += [(xs[j], z0, xs[j + 1], z1) for j in range(n)]
    rects.append((0.0, da, L, da + cw))
    return rects, len(rects) - 1


def _hall_layout(rng) -> tuple[list, int | None]:
    """One large room (50-130 m^2), or two side by side, sometimes with a corridor along one side."""
    area = rng.uniform(50.0, 130.0)
    W = math.sqrt(area * rng.uniform(1.0, 2.0))
    D = area / W
    if rng.random() < 0.5:
        return [(0.0, 0.0, W, D)], None
    m = W * rng.uniform(0.35, 0.65)
    return [(0.0, 0.0, m, D), (m, 0.0, W, D)], None


def layout(rng, style: str) -> tuple[list, int | None]:
    if style == "office":
        return _office_layout(rng)
    if style == "hall":
        return _hall_layout(rng)
    return _layout(rng)  # apartment and open plan: v1's layouts (open plans open their walls below)


def _open_walls(rng, rects, corridor, doors: list[Door], share: float) -> set[int]:
    """Open plan: walls between neighbouring rooms opened over most of their length (no lintel). Returns the
    indices (into ``doors``) of the openings; a wall that had a door has it widened."""
    opened: set[int] = set()
    by_rooms = {d.rooms: k for k, d in enumerate(doors)}
    n = len(rects)
    for i in range(n):
        for j in range(i + 1, n):
            if corridor in (i, j) and rng.random() < 0.5:
                continue
            e = _shared_edge(rects[i], rects[j])
            if e is None or e[3] - e[2] < 1.6 or rng.random() > share:
                continue
            axis, coord, lo, hi = e
            keep = rng.uniform(0.2, 0.6)  # wall left at each end
            w = max(0.9, (hi - lo) - 2 * keep)
            d = Door(axis, coord, (lo + hi) / 2, w, (i, j))
            if (i, j) in by_rooms:
                doors[by_rooms[(i, j)]] = d
                opened.add(by_rooms[(i, j)])
            else:
                doors.append(d)
                opened.add(len(doors) - 1)
    return opened


# ---------------------------------------------------------------------------------------- materials
WALL_FAMILIES = {
    "paint": 0.45,
    "wallpaper": 0.13,
    "concrete": 0.1,
    "brick": 0.08,
    "noise": 0.14,
    "marble": 0.04,
    "wood": 0.06,
}
FLOOR_FAMILIES = {
    "wood": 0.22,
    "parquet": 0.1,
    "tiles": 0.15,
    "carpet": 0.14,
    "concrete": 0.1,
    "linoleum": 0.1,
    "noise": 0.1,
    "marble": 0.09,
}


def _family(rng, table: dict) -> str:
    names = list(table)
    p = np.array([table[k] for k in names], float)
    return str(names[int(rng.choice(len(names), p=p / p.sum()))])


def surface(rng, family: str, size: int = 512) -> np.ndarray:
    """A texture of ``family`` with its brightness and tint jittered."""
    make = {
        "paint": lambda: tx.paint(rng, size // 2),
        "wallpaper": lambda: tx.wallpaper(rng, size),
        "concrete": lambda: tx.concrete(rng, size),
        "brick": lambda: tx.brick(rng, size),
        "noise": lambda: tx.photo_noise(rng, size),
        "marble": lambda: tx.marble(rng, size),
        "wood": lambda: tx.wood(rng, size, planks=int(rng.integers(3, 10))),
        "parquet": lambda: tx.parquet(rng, size),
        "tiles": lambda: tx.tiles(rng, size),
        "carpet": lambda: tx.carpet(rng, size),
        "linoleum": lambda: tx.linoleum(rng, size // 2),
    }[family]
    return tx.jitter(rng, make())


def _room_materials(b: MeshBuilder, rng, kind: str, base: dict) -> dict:
    m = dict(base)
    floor = "tiles" if kind in ("kitchen", "bathroom") and rng.random() < 0.6 else _family(rng, FLOOR_FAMILIES)
    m["floor"] = b.material(f"{kind}-floor", surface(rng, floor), rng.uniform(1.5, 5.0))
    wall = _family(rng, WALL_FAMILIES)
    m["wall"] = b.material(f"{kind}-wall", surface(rng, wall), rng.uniform(1.5, 5.0))
    m["wood"] = b.material(f"{kind}-wood", surface(rng, "wood", 256), rng.uniform(0.8, 1.5))
    m["fabric"] = b.material(f"{kind}-fabric", tx.jitter(rng, tx.fabric(rng, 256)), rng.uniform(0.6, 1.2))
    m["sheet"] = b.material(f"{kind}-sheet", tx.fabric(rng, 256), 1.0)
    m["accent"] = b.material(f"{kind}-accent", tx.solid(rng, 128, noise=0.25), 1.0)
    m["top"] = b.material(f"{kind}-top", surface(rng, _family(rng, {"paint": 1, "marble": 1, "wood": 1}), 256), 1.0)
    m["books"] = b.material(f"{kind}-books", tx.books(rng, 256), 1.0)
    m["rug"] = b.material(f"{kind}-rug", tx.carpet(rng, 256), rng.uniform(1.0, 2.0))
    m["cardboard"] = b.material(
        f"{kind}-cardboard",
        tx.solid(rng, 64, color=tx.random_color(rng, hue=(0.07, 0.11), sat=(0.3, 0.6), val=(0.45, 0.75)), noise=0.2),
        0.5,
    )
    return m


def _scene_materials(b: MeshBuilder, rng) -> dict:
    from .procedural import _scene_materials as v1_materials

    m = v1_materials(b, rng)
    m["ceiling"] = b.material(
        "ceiling-v2", surface(rng, _family(rng, {"paint": 3, "concrete": 1, "noise": 1}), 256), 2.0
    )
    m["screen"] = b.material("screen", tx.solid(rng, 32, color=(0.05, 0.06, 0.08), noise=0.1), 0.5)
    m["white"] = b.material("white", tx.solid(rng, 64, color=(0.92, 0.92, 0.9), noise=0.05), 0.5)
    m["door"] = b.material("door", tx.jitter(rng, tx.door_panel(rng)), 0.9)
    return m


# ---------------------------------------------------------------------------------------- furnishing
class _Furnisher2(Furnisher):
    """v1's furnisher with v2's clutter and wall fittings."""

    def add2(self, kind: str) -> None:
        """A v2 piece; v1's kinds go to ``add``."""
        if kind not in ("chair", "stool", "boxes", "bin", "coatrack", "pole", "monitor-desk"):
            self.add(kind)
            return
        rng, m = self.rng, self.mats
        size = {"chair": 0.5, "stool": 0.4, "boxes": rng.uniform(0.4, 0.8), "bin": 0.35, "coatrack": 0.45, "pole": 0.2}[
            kind
        ]
        spot = self.place(kind, size, size, "free" if kind in ("chair", "stool", "pole") else "wall")
        if spot is None:
            return
        o, ex, ez, fp = spot
        self.taken.append(fp)
        boxes, cyl = self._parts(kind, size, m)
        self._build(kind, o, ex, ez, boxes, cyl, [])

    def _parts(self, kind, s, m):
        """Boxes and cylinders of one piece in its local frame (x along the wall, z out of it, y up)."""
        rng = self.rng
        boxes, cyl = [], []
        h2 = s / 2
        if kind == "chair":
            boxes.append(((-0.21, 0.43, 0.04), (0.21, 0.47, 0.46), m["fabric"]))
            for lx in (-0.21, 0.17):
                for lz in (0.04, 0.42):
                    boxes.append(((lx, 0, lz), (lx + 0.04, 0.43, lz + 0.04), m["metal"]))
            boxes.append(((-0.21, 0.47, 0.04), (0.21, 0.9, 0.08), m["wood"]))
        elif kind == "stool":
            cyl.append(((0.0, 0.62, h2), 0.17, 0.04, m["wood"]))
            for a in range(3):
                ang = 2 * math.pi * a / 3
                cyl.append(((0.12 * math.cos(ang), 0.0, h2 + 0.12 * math.sin(ang)), 0.015, 0.62, m["metal"]))
        elif kind == "boxes":
            y = 0.0
            for _ in range(int(rng.integers(1, 4))):
                w, d, h = s * rng.uniform(0.6, 1.0), s * rng.uniform(0.6, 1.0), rng.uniform(0.25, 0.55)
                boxes.append(((-w / 2, y, 0.02), (w / 2, y + h, 0.02 + d), m["cardboard"]))
                y += h
        elif kind == "bin":
            cyl.append(((0.0, 0.0, 0.2), 0.16, rng.uniform(0.35, 0.7), m["accent"]))
        elif kind == "coatrack":
            cyl.append(((0.0, 0.0, 0.22), 0.2, 0.03, m["metal"]))
            cyl.append(((0.0, 0.03, 0.22), 0.02, 1.7, m["metal"]))
            boxes.append(((-0.2, 1.55, 0.2), (0.2, 1.58, 0.24), m["metal"]))
        else:  # pole: a thin column from floor to ceiling
            cyl.append(((0.0, 0.0, 0.1), rng.uniform(0.03, 0.09), self.wall_h, m["metal"]))
        return boxes, cyl

    def monitors(self) -> None:
        """A monitor on some desks and tables of the room (what ``add`` placed there)."""
        for ob in [o for o in self.objects if o.room == self.room.index and o.category in ("desk", "table")]:
            if self.rng.random() > (0.8 if ob.category == "desk" else 0.15):
                continue
            cx, cz = (ob.lo[0] + ob.hi[0]) / 2, (ob.lo[2] + ob.hi[2]) / 2
            w = self.rng.uniform(0.45, 0.7)
            top = 0.74
            if ob.hi[0] - ob.lo[0] >= ob.hi[2] - ob.lo[2]:
                self.b.box((cx - w / 2, top, cz - 0.03), (cx + w / 2, top + 0.35, cz + 0.03), self.mats["screen"])
            else:
                self.b.box((cx - 0.03, top, cz - w / 2), (cx + 0.03, top + 0.35, cz + w / 2), self.mats["screen"])

    def wall_fitting(self, kind: str, width: float, height: float, y0: float, depth: float, mat: int, face=None):
        """A flat fitting on a wall away from doors (window, whiteboard, radiator, a closed door): a box of
        ``mat``, and with ``face`` (a texture) that picture fitted on a quad 1 mm in front of it."""
        rng = self.rng
        for _ in range(20):
            side = str(rng.choice(list("NSWE")))
            wl = self._wall_len(side)
            if wl < width + 0.6:
                continue
            along = rng.uniform(width / 2 + 0.3, wl - width / 2 - 0.3)
            o, ex, ez = self._wall_frame(side, along)
            if any(
                np.abs(o - (np.array([d.center, d.coord]) if d.axis == "x" else np.array([d.coord, d.center]))).max()
                < d.width / 2 + width / 2 + 0.3
                for d in self.doors
            ):
                continue
            lo, hi = self._to_world(o, ex, ez, (-width / 2, y0, 0.0), (width / 2, y0 + height, depth))
            if kind in ("radiator", "door") and not self._free((lo[0], lo[2], hi[0], hi[2]), margin=0.05):
                continue
            self.b.current_object = len(self.objects)
            self.b.box(lo, hi, mat)
            if face is not None:
                tex = self.b.material(f"{kind}{len(self.b.materials)}", face, 1.0)
                f = o + ez * (depth + 0.001)
                a, c = f - ex * (width / 2 - 0.04), f + ex * (width / 2 - 0.04)
                right = np.cross(-np.array([ez[0], 0, ez[1]]), [0, 1, 0])
                if np.dot(right, [ex[0], 0, ex[1]]) < 0:
                    a, c = c, a
                ya, yb = y0 + 0.04, y0 + height - 0.04
                self.b.quad((a[0], ya, a[1]), (c[0], ya, c[1]), (c[0], yb, c[1]), (a[0], yb, a[1]), tex)
            self.b.current_object = -1
            self.objects.append(
                SceneObject(len(self.objects), kind, self.room.index, tuple(map(float, lo)), tuple(map(float, hi)))
            )
            if kind in ("radiator", "door"):
                self.taken.append((lo[0], lo[2], hi[0], hi[2]))
            return

    def window(self) -> None:
        """A window: a frame on the wall with the outside fitted in it, its lower edge 0.75-1 m up."""
        rng = self.rng
        w, h = rng.uniform(0.8, 2.0), rng.uniform(1.0, 1.6)
        y0 = rng.uniform(0.75, 1.0)
        h = min(h, self.wall_h - 0.2 - y0)
        if h < 0.6:
            return
        view = tx.window_view(rng, 160, int(160 * w / h))
        self.wall_fitting("window", w, h, y0, 0.03, self.mats["frame"], face=view)


# --------------------------------------------------------------------------------------------- scene
def _kinds(rng, n: int, corridor: int | None, style: str) -> list[str]:
    kinds: list[str] = []
    order = list(rng.permutation(ROOM_KINDS))
    for i in range(n):
        if i == corridor:
            kinds.append("corridor")
        elif style == "hall":
            kinds.append("hall")
        elif style == "office" and rng.random() < 0.7:
            kinds.append("office")
        else:
            k = len([x for x in kinds if x != "corridor"])
            kinds.append(str(order[k % len(order)]) if k < len(order) else str(rng.choice(["bedroom", "office"])))
    return kinds


def _lighting(rng, rooms: list[Room], wall_h: float) -> Lighting:
    strength = np.where(
        rng.random(len(rooms)) < 0.2, rng.uniform(0.25, 0.5, len(rooms)), rng.uniform(0.7, 1.6, len(rooms))
    )
    direction = (rng.uniform(-1, 1), rng.uniform(0.3, 1.0), rng.uniform(-1, 1))
    return Lighting(
        positions=np.array(
            [[(r.rect[0] + r.rect[2]) / 2, wall_h - 0.3, (r.rect[1] + r.rect[3]) / 2] for r in rooms], np.float32
        ),
        colors=np.stack([_light_color(rng) * s for s, _ in zip(strength, rooms)]).astype(np.float32),
        ambient=float(rng.uniform(0.12, 0.5)),
        falloff_per_m2=float(rng.uniform(0.02, 0.1)),
        directional=tuple(float(v) for v in direction),
        directional_strength=float(rng.uniform(0.2, 0.6)),
    )


def _shell(b, rng, rooms, room_mats, rects, doors, opened, wall_h) -> None:
    """Floors, ceilings, walls (one box per room side, in that room's material) and lintels over doors."""
    for r, m in zip(rooms, room_mats):
        x0, z0, x1, z1 = r.rect
        b.box((x0 - WALL_T / 2, -0.05, z0 - WALL_T / 2), (x1 + WALL_T / 2, 0.0, z1 + WALL_T / 2), m["floor"])
        b.box(
            (x0 - WALL_T / 2, wall_h, z0 - WALL_T / 2), (x1 + WALL_T / 2, wall_h + 0.05, z1 + WALL_T / 2), m["ceiling"]
        )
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
    for k, d in enumerate(doors):
        if k in opened:
            continue  # an open-plan opening: no lintel
        g0, g1 = d.center - d.width / 2, d.center + d.width / 2
        mat = room_mats[d.rooms[0]]["wall"]
        if d.axis == "x":
            b.box((g0, DOOR_H, d.coord - WALL_T / 2), (g1, wall_h, d.coord + WALL_T / 2), mat)
        else:
            b.box((d.coord - WALL_T / 2, DOOR_H, g0), (d.coord + WALL_T / 2, wall_h, g1), mat)


def _door_leaves(b, rng, doors, opened, mats) -> None:
    """Some doorways get their leaf, opened 90 degrees into one room at the doorway's edge."""
    for k, d in enumerate(doors):
        if k in opened or rng.random() > 0.55:
            continue
        hinge = d.center + (d.width / 2 if rng.random() < 0.5 else -d.width / 2)
        into = 1.0 if rng.random() < 0.5 else -1.0
        a0, a1 = sorted((hinge, hinge - np.sign(hinge - d.center) * 0.04))
        c0, c1 = sorted((d.coord + into * WALL_T / 2, d.coord + into * (WALL_T / 2 + d.width * 0.95)))
        if d.axis == "x":
            b.box((a0, 0.0, c0), (a1, 2.0, c1), mats["door"])
        else:
            b.box((c0, 0.0, a0), (c1, 2.0, a1), mats["door"])


def _hall_structure(b, rng, room: Room, mats: dict, wall_h: float) -> list:
    """Partitions (cubicle walls or full walls) and pillars inside a hall; their footprints (taken)."""
    x0, z0, x1, z1 = room.rect
    taken = []
    for _ in range(int(rng.integers(1, 5))):
        horizontal = rng.random() < 0.5
        length = rng.uniform(1.5, 4.0)
        h = wall_h if rng.random() < 0.3 else rng.uniform(1.2, 1.8)
        if x1 - x0 < 3.0 or z1 - z0 < 3.0:  # no room for a partition 1.5 m off the walls (v2 seed 8072)
            continue
        cx, cz = rng.uniform(x0 + 1.5, x1 - 1.5), rng.uniform(z0 + 1.5, z1 - 1.5)
        if horizontal:
            lo, hi = (cx - length / 2, 0.0, cz - 0.05), (cx + length / 2, h, cz + 0.05)
        else:
            lo, hi = (cx - 0.05, 0.0, cz - length / 2), (cx + 0.05, h, cz + length / 2)
        if lo[0] < x0 + 1.0 or hi[0] > x1 - 1.0 or lo[2] < z0 + 1.0 or hi[2] > z1 - 1.0:
            continue
        b.box(lo, hi, mats["wall"] if h == wall_h else mats["fabric"])
        taken.append((lo[0], lo[2], hi[0], hi[2]))
    if rng.random() < 0.5:
        s = rng.uniform(0.25, 0.5)
        for px in np.arange(x0 + rng.uniform(2.5, 4.0), x1 - 1.5, rng.uniform(3.5, 6.0)):
            pz = (z0 + z1) / 2
            b.box((px - s / 2, 0.0, pz - s / 2), (px + s / 2, wall_h, pz + s / 2), mats["wall"])
            taken.append((px - s / 2, pz - s / 2, px + s / 2, pz + s / 2))
    return taken


def _furnish(b, rng, rooms, room_mats, doors, objects, wall_h, exterior) -> None:
    for r, m in zip(rooms, room_mats):
        f = _Furnisher2(b, rng, m, r, doors, objects, wall_h)
        if r.kind == "hall":
            f.taken += _hall_structure(b, rng, r, m, wall_h)
            items = []
        else:
            items = FURNITURE[r.kind]
            items = items[: len(items) if r.kind != "corridor" else int(rng.integers(1, 3))]
        for kind in [*items, *EXTRA[r.kind]]:
            f.add2(kind)
        f.monitors()
        f.pictures(int(rng.integers(0, 4)))
        if r.index in exterior and rng.random() < 0.7:
            for _ in range(int(rng.integers(1, 3))):
                f.window()
        if rng.random() < 0.25:  # a closed door that leads nowhere
            f.wall_fitting("door", 0.9, 2.0, 0.0, 0.03, m["frame"], face=tx.door_panel(rng))
        if r.kind in ("office", "hall") and rng.random() < 0.5:
            w, h = rng.uniform(1.0, 2.0), rng.uniform(0.8, 1.2)
            f.wall_fitting("whiteboard", w, h, 0.9, 0.02, m["frame"], face=tx.whiteboard(rng, 128, int(128 * w / h)))
        if rng.random() < 0.3:
            f.wall_fitting("radiator", rng.uniform(0.6, 1.4), 0.6, 0.12, 0.1, m["white"])


def build_apartment(seed: int, attempt: int = 0, looks=None) -> Scene:
    """One generation attempt (no validity check): see ``generate``. ``looks`` (the class
    ``procedural_v3.Look``: its salt, its version, ``draw``) restyles the same machinery into generator v3's plain
    interiors, one look drawn from this attempt's generator; None: v2."""
    salt = GENERATOR_SALT if looks is None else looks.SALT
    rng = np.random.default_rng(np.random.SeedSequence([salt, int(seed), int(attempt)]))
    look = None if looks is None else looks.draw(rng)
    style = str(list(STYLES)[int(rng.choice(len(STYLES), p=list(STYLES.values())))])
    rects, corridor = layout(rng, style)
    doors = _doors(rng, rects, corridor) if len(rects) > 1 else []
    opened = _open_walls(rng, rects, corridor, doors, 0.6) if style in ("open", "hall") else set()
    wall_h = float(rng.uniform(2.3, 3.6))
    b = MeshBuilder(rng)
    base = _scene_materials(b, rng)
    kinds = _kinds(rng, len(rects), corridor, style)
    rooms = [Room(i, kinds[i], tuple(map(float, r))) for i, r in enumerate(rects)]
    if look is not None and look.shared_surfaces:  # one wall, floor... for the whole building
        room_mats = [_room_materials(b, rng, rooms[0].kind, base)] * len(rooms)
    else:
        room_mats = [_room_materials(b, rng, r.kind, base) for r in rooms]
    _shell(b, rng, rooms, room_mats, rects, doors, opened, wall_h)
    furnished = look is None or look.furnished
    if furnished:
        _door_leaves(b, rng, doors, opened, base)
    xs = [c for r in rects for c in (r[0], r[2])]
    zs = [c for r in rects for c in (r[1], r[3])]
    exterior = {
        r.index
        for r in rooms
        if min(abs(r.rect[0] - min(xs)), abs(r.rect[2] - max(xs)), abs(r.rect[1] - min(zs)), abs(r.rect[3] - max(zs)))
        < 1e-6
    }
    objects: list[SceneObject] = []
    if furnished:
        _furnish(b, rng, rooms, room_mats, doors, objects, wall_h, exterior)
    version = GENERATOR_VERSION if look is None else look.VERSION
    scene = b.build(
        scene_id_for(seed, version),
        _lighting(rng, rooms, wall_h) if look is None else look.lighting(rng, rooms, wall_h),
        rooms=rooms,
        objects=objects,
        meta={
            "generator": version,
            "seed": int(seed),
            "attempt": int(attempt),
            "style": style,
            "wall_height_m": wall_h,
            "doors": [d.__dict__ for d in doors],
            "opened": sorted(opened),
            "corridor": corridor,
            **({} if look is None else {"look": look.kind}),
        },
    )
    scene.tri_light = assign_room_lights(scene.vertices, scene.triangles, rooms)
    if look is not None:
        look.finish(rng, scene)
    return scene


def generate(seed: int) -> Scene:
    """The interior for ``seed``: the first attempt whose rooms are all reachable (v1's rule)."""
    return first_valid(build_apartment, seed, GENERATOR_VERSION)
