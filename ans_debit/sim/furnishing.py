"""Furnishing a procedural room (generators v1 and v2): ``Furnisher`` places the pieces of a room's kind
against its walls or free on its floor, keeping doorways clear, and hangs pictures; ``PIECES`` builds each
kind's geometry in its local frame (x along the wall, z out of it, y up) as boxes, cylinders and spheres.

Every piece draws from the room's generator in a fixed order (its footprint, its spot, then its parts), so the
same seed furnishes the same room.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures as tx
from .scene import MeshBuilder, Room, SceneObject

WALL_T = 0.10
"""Wall thickness (metres)."""


@dataclass
class Door:
    """A doorway in the wall between two rooms (the layout's; the furnisher keeps 1 m on both sides clear)."""

    axis: str  # "x": the wall runs along X at z = coord; "z": runs along Z at x = coord
    coord: float
    center: float
    width: float
    rooms: tuple[int, int]


Parts = tuple[list, list, list]
"""A piece's geometry in its local frame: boxes (lo, hi, material), cylinders ((x, y, z), radius, height,
material) and spheres ((x, y, z), radius, material)."""


def _footprint(rng, kind: str) -> tuple[float, float, str]:
    """A piece's width along the wall, depth out of it, and where it stands ("wall" or "free"). Every kind's
    size is drawn, whichever is asked for, so the generator's stream does not depend on the kind."""
    return {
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


def _sofa(rng, m: dict, w: float, d: float) -> Parts:
    hw, fab = w / 2, m["fabric"]
    boxes = [
        ((-hw, 0, 0), (hw, 0.42, d), fab),
        ((-hw, 0, 0), (hw, 0.85, 0.2), fab),
        ((-hw, 0, 0), (-hw + 0.16, 0.62, d), fab),
        ((hw - 0.16, 0, 0), (hw, 0.62, d), fab),
    ]
    return boxes, [], []


def _bed(rng, m: dict, w: float, d: float) -> Parts:
    hw, wood = w / 2, m["wood"]
    boxes = [
        ((-hw, 0, 0), (hw, 0.3, d), wood),
        ((-hw + 0.03, 0.3, 0.05), (hw - 0.03, 0.52, d - 0.03), m["sheet"]),
        ((-hw, 0, 0), (hw, 1.0, 0.06), wood),
        ((-hw + 0.15, 0.52, 0.1), (hw - 0.15, 0.64, 0.5), m["fabric"]),
    ]
    return boxes, [], []


def _shelf(rng, m: dict, w: float, d: float) -> Parts:
    hw, wood = w / 2, m["wood"]
    h = rng.uniform(1.6, 2.1)
    boxes = [
        ((-hw, 0, 0), (-hw + 0.03, h, d), wood),
        ((hw - 0.03, 0, 0), (hw, h, d), wood),
        ((-hw, 0, 0), (hw, h, 0.02), m["books"]),
    ]
    for k in range(5):
        y = 0.05 + k * (h - 0.08) / 4
        boxes.append(((-hw, y, 0), (hw, y + 0.025, d), wood))
    return boxes, [], []


def _cabinet(rng, m: dict, w: float, d: float) -> Parts:
    hw, accent, metal = w / 2, m["accent"], m["metal"]
    h = rng.uniform(0.8, 1.0) if rng.random() < 0.7 else rng.uniform(1.6, 1.9)
    boxes = [
        ((-hw, 0, 0), (hw, h, d), m["wood"]),
        ((-hw + 0.03, 0.08, d), (-0.01, h - 0.04, d + 0.015), accent),
        ((0.01, 0.08, d), (hw - 0.03, h - 0.04, d + 0.015), accent),
        ((-0.06, h * 0.6, d + 0.015), (-0.03, h * 0.6 + 0.12, d + 0.035), metal),
        ((0.03, h * 0.6, d + 0.015), (0.06, h * 0.6 + 0.12, d + 0.035), metal),
    ]
    return boxes, [], []


def _counter(rng, m: dict, w: float, d: float) -> Parts:
    hw = w / 2
    boxes = [
        ((-hw, 0, 0), (hw, 0.86, d), m["accent"]),
        ((-hw, 0.86, 0), (hw, 0.9, d + 0.02), m["top"]),
        ((-hw, 1.45, 0), (hw, 2.1, 0.35), m["wood"]),
    ]
    return boxes, [], []


def _bathtub(rng, m: dict, w: float, d: float) -> Parts:
    return [((-w / 2, 0, 0), (w / 2, 0.55, d), m["ceramic"])], [], []


def _chair(boxes: list, m: dict, cx: float, cz0: float, front: bool) -> None:
    """A chair (seat, four legs, backrest) whose seat starts at (cx, cz0), its back away from the table
    when it stands in ``front`` of it."""
    sw = 0.42
    s0, s1 = (cx - sw / 2, cz0), (cx + sw / 2, cz0 + sw)
    boxes.append(((s0[0], 0.43, s0[1]), (s1[0], 0.47, s1[1]), m["fabric"]))
    for lx in (s0[0], s1[0] - 0.04):
        for lz in (s0[1], s1[1] - 0.04):
            boxes.append(((lx, 0, lz), (lx + 0.04, 0.43, lz + 0.04), m["metal"]))
    bz = s1[1] - 0.04 if front else s0[1]
    boxes.append(((s0[0], 0.47, bz), (s1[0], 0.9, bz + 0.04), m["wood"]))


def _table(rng, m: dict, w: float, d: float, desk: bool = False) -> Parts:
    """A table (a desk: against a wall, metal legs, 1-2 chairs in front) with its chairs (2-4 for a table:
    in front of and behind it)."""
    hw, h, wood = w / 2, 0.74, m["wood"]
    top = m["top"] if desk else wood
    boxes = [((-hw, h - 0.04, 0), (hw, h, d), top)]
    for lx in (-hw + 0.03, hw - 0.08):
        for lz in (0.03, d - 0.08):
            boxes.append(((lx, 0, lz), (lx + 0.05, h - 0.04, lz + 0.05), m["metal"] if desk else wood))
    n_ch = int(rng.integers(1, 3)) if desk else int(rng.integers(2, 5))
    for k in range(n_ch):
        cx = -hw + (k + 0.5) * w / n_ch if desk or k < 2 else 0.0
        front = desk or k % 2 == 0
        cz0 = d + 0.05 if front else -0.5
        if not desk and k >= 2:
            cz0 = d + 0.05 if k == 2 else -0.5
            cx = -hw / 2 if k == 2 else hw / 2
        _chair(boxes, m, cx, cz0, front)
    return boxes, [], []


def _desk(rng, m: dict, w: float, d: float) -> Parts:
    return _table(rng, m, w, d, desk=True)


def _plant(rng, m: dict, w: float, d: float) -> Parts:
    r = rng.uniform(0.14, 0.22)
    ph = rng.uniform(0.3, 0.45)
    cyl = [((0.0, 0.0, 0.25), r, ph, m["pot"])]
    rr = rng.uniform(0.28, 0.42)
    sph = [((0.0, ph + rr * 0.8, 0.25), rr, m["leaves"])]
    if rng.random() < 0.5:
        sph.append(((0.05, ph + rr * 1.7, 0.22), rr * 0.7, m["leaves"]))
    return [], cyl, sph


def _lamp(rng, m: dict, w: float, d: float) -> Parts:
    metal = m["metal"]
    cyl = [
        ((0.0, 0.0, 0.2), 0.16, 0.03, metal),
        ((0.0, 0.03, 0.2), 0.02, 1.45, metal),
        ((0.0, 1.45, 0.2), 0.2, 0.3, m["shade"]),
    ]
    return [], cyl, []


PIECES = {
    "sofa": _sofa,
    "bed": _bed,
    "shelf": _shelf,
    "cabinet": _cabinet,
    "counter": _counter,
    "bathtub": _bathtub,
    "table": _table,
    "desk": _desk,
    "plant": _plant,
    "lamp": _lamp,
}
"""Each kind's geometry: (rng, materials, width, depth) -> Parts."""


class Furnisher:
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
        """Place one piece of ``kind`` against a wall or free in the room (nothing where none fits)."""
        w, d, mode = _footprint(self.rng, kind)
        if kind == "rug":
            self._rug(w, d)
            return
        spot = self.place(kind, w, d, mode)
        if spot is None:
            return
        o, ex, ez, fp = spot
        self.taken.append(fp)
        boxes, cyl, sph = PIECES[kind](self.rng, self.mats, w, d)
        if kind in ("table", "desk"):  # the chairs around it keep their space clear too
            lo, hi = self._to_world(o, ex, ez, (-w / 2, 0, -0.5), (w / 2, 1, d + 0.5))
            self.taken[-1] = (lo[0], lo[2], hi[0], hi[2])
        self._build(kind, o, ex, ez, boxes, cyl, sph)

    def _rug(self, w: float, d: float) -> None:
        """A rug: flat, below the obstacle band, so it may lie anywhere free of the walls."""
        rng = self.rng
        ix0, iz0, ix1, iz1 = self.inner
        if ix1 - ix0 < w + 0.4 or iz1 - iz0 < d + 0.4:
            return
        cx, cz = (
            rng.uniform(ix0 + 0.2 + w / 2, ix1 - 0.2 - w / 2),
            rng.uniform(iz0 + 0.2 + d / 2, iz1 - 0.2 - d / 2),
        )
        self.b.box((cx - w / 2, 0.0, cz - d / 2), (cx + w / 2, 0.012, cz + d / 2), self.mats["rug"], skip_bottom=True)

    def _build(self, kind: str, o, ex, ez, boxes, cyl, sph) -> None:
        """Add a piece's parts (local frame) to the mesh as one scene object."""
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
