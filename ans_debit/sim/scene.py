"""Scene data: a textured triangle soup in the world frame (``mapping.frames``), plus lights, rooms and
objects, and a builder that makes boxes, cylinders, spheres and quads with per-face texture coordinates.

Colour model. Every triangle has a material (a texture tile) and texture coordinates at its three
corners; a hit's albedo is the texel at the interpolated coordinates (nearest texel, wrapped, OpenGL
convention: v = 0 at the bottom row of the image). Meshes with vertex colours also carry per-corner
colours, multiplied in. Shading is Lambertian with one point light per room (``tri_light``) plus
ambient; triangles with ``tri_light == -1`` use the scene's directional light.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Material:
    """A texture tile: ``texture`` (H, W, 3) uint8, repeating every ``tile_m`` metres for procedural UVs."""

    name: str
    texture: np.ndarray
    tile_m: float = 1.0


@dataclass
class Room:
    """An axis-aligned room of a procedural apartment: ``rect`` = (x0, z0, x1, z1) in metres."""

    index: int
    kind: str
    rect: tuple[float, float, float, float]

    @property
    def area_m2(self) -> float:
        x0, z0, x1, z1 = self.rect
        return (x1 - x0) * (z1 - z0)

    def contains(self, x: float, z: float) -> bool:
        x0, z0, x1, z1 = self.rect
        return x0 <= x <= x1 and z0 <= z <= z1


@dataclass
class SceneObject:
    """A piece of furniture (an Instance-ImageNav goal candidate): axis-aligned bounds in world metres."""

    object_id: int
    category: str
    room: int
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def center(self) -> np.ndarray:
        return (np.asarray(self.lo) + np.asarray(self.hi)) / 2.0


@dataclass
class Lighting:
    """Per-room point lights and a directional fallback. Radiance = albedo * (ambient + diffuse terms)."""

    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    """(L, 3) point-light positions, world metres."""
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    """(L, 3) point-light RGB intensities (about 1 at 1-3 m)."""
    ambient: float = 0.35
    """Ambient term, the same for every surface."""
    falloff_per_m2: float = 0.04
    """Point lights fall off as 1 / (1 + falloff * d^2)."""
    directional: tuple[float, float, float] = (0.3, 0.8, 0.5)
    """Direction *towards* the directional light (world; normalised on use)."""
    directional_strength: float = 0.45


@dataclass
class Scene:
    """A renderable, navigable scene. Arrays are indexed by triangle; see the module docstring."""

    scene_id: str
    vertices: np.ndarray  # (V, 3) float32, world metres
    triangles: np.ndarray  # (T, 3) int32
    tri_material: np.ndarray  # (T,) int32
    corner_uv: np.ndarray  # (T, 3, 2) float32
    materials: list[Material]
    tri_light: np.ndarray  # (T,) int32, -1 = directional light
    lighting: Lighting
    floor_y: float = 0.0
    corner_color: np.ndarray | None = None  # (T, 3, 3) float32 in [0, 1], or None
    tri_object: np.ndarray | None = None  # (T,) int32 index into ``objects``, -1 = none
    rooms: list[Room] = field(default_factory=list)
    objects: list[SceneObject] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        T = len(self.triangles)
        assert self.vertices.ndim == 2 and self.vertices.shape[1] == 3, self.vertices.shape
        assert self.triangles.shape == (T, 3) and self.tri_material.shape == (T,)
        assert self.corner_uv.shape == (T, 3, 2) and self.tri_light.shape == (T,)
        assert self.corner_color is None or self.corner_color.shape == (T, 3, 3)
        if self.tri_object is None:
            self.tri_object = np.full(T, -1, np.int32)
        assert self.tri_object.shape == (T,)
        self._navgrid = None

    @property
    def navgrid(self):
        """The scene's navigable grid (``NavGrid``), derived on first use with the default config."""
        if self._navgrid is None:
            from .navgrid import NavGridConfig, navgrid_from_scene

            self._navgrid = navgrid_from_scene(self, NavGridConfig())
        return self._navgrid

    def attach_navgrid(self, grid) -> None:
        """Use ``grid`` as this scene's navigable grid (made with a non-default config or start)."""
        self._navgrid = grid

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(0), self.vertices.max(0)

    def digest(self) -> str:
        """A short hash of geometry, materials and textures (determinism checks)."""
        h = hashlib.sha256()
        for a in (self.vertices, self.triangles, self.tri_material, self.corner_uv, self.tri_light):
            h.update(np.ascontiguousarray(a).tobytes())
        for m in self.materials:
            h.update(m.texture.tobytes())
        return h.hexdigest()[:16]


class MeshBuilder:
    """Accumulates textured primitives. Procedural UVs are planar in metres / ``tile_m`` with a random
    offset per primitive (so one material never shows the same patch twice)."""

    def __init__(self, rng: np.random.Generator, max_edge_m: float = 1.0):
        self.rng = rng
        self.max_edge_m = max_edge_m
        """Quads are tessellated into cells no longer than this, so per-vertex lighting stays smooth."""
        self.materials: list[Material] = []
        self._v: list[np.ndarray] = []
        self._uv: list[np.ndarray] = []
        self._mat: list[int] = []
        self._obj: list[int] = []
        self.current_object = -1
        """Object id given to the triangles emitted from now on (-1 = none)."""

    def material(self, name: str, texture: np.ndarray, tile_m: float) -> int:
        self.materials.append(Material(name, texture, tile_m))
        return len(self.materials) - 1

    def _emit(self, corners: np.ndarray, uvs: np.ndarray, mat: int) -> None:
        """corners (T, 3, 3) world, uvs (T, 3, 2)."""
        self._v.append(np.asarray(corners, np.float32).reshape(-1, 3, 3))
        self._uv.append(np.asarray(uvs, np.float32).reshape(-1, 3, 2))
        self._mat.extend([mat] * len(self._v[-1]))
        self._obj.extend([self.current_object] * len(self._v[-1]))

    def quad(self, p0, p1, p2, p3, mat: int, uv=((0, 0), (1, 0), (1, 1), (0, 1))) -> None:
        """A planar quad with corners in counter-clockwise order seen from its front, and their UVs;
        tessellated (bilinearly) into cells no longer than ``max_edge_m``."""
        P = np.array([p0, p1, p2, p3], np.float64)
        U = np.array(uv, np.float64)
        nu = max(1, int(np.ceil(max(np.linalg.norm(P[1] - P[0]), np.linalg.norm(P[2] - P[3])) / self.max_edge_m)))
        nv = max(1, int(np.ceil(max(np.linalg.norm(P[3] - P[0]), np.linalg.norm(P[2] - P[1])) / self.max_edge_m)))
        su, sv = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")

        def bil(C):  # (4, k) corners -> (nu + 1, nv + 1, k)
            return (
                ((1 - su) * (1 - sv))[..., None] * C[0]
                + (su * (1 - sv))[..., None] * C[1]
                + (su * sv)[..., None] * C[2]
                + ((1 - su) * sv)[..., None] * C[3]
            )

        G, GU = bil(P), bil(U)
        a, b, c, d = (G[:-1, :-1], G[1:, :-1], G[1:, 1:], G[:-1, 1:])
        ua, ub, uc, ud = (GU[:-1, :-1], GU[1:, :-1], GU[1:, 1:], GU[:-1, 1:])
        tris = np.concatenate([np.stack([a, b, c], -2).reshape(-1, 3, 3), np.stack([a, c, d], -2).reshape(-1, 3, 3)])
        uvs = np.concatenate(
            [np.stack([ua, ub, uc], -2).reshape(-1, 3, 2), np.stack([ua, uc, ud], -2).reshape(-1, 3, 2)]
        )
        self._emit(tris, uvs, mat)

    def _planar_uv(self, P: np.ndarray, normal: np.ndarray, tile_m: float, offset: np.ndarray) -> np.ndarray:
        n = normal / np.linalg.norm(normal)
        if abs(n[1]) > 0.7:  # horizontal face: u along +X, v along -Z
            u, v = P[:, 0], -P[:, 2]
        else:  # vertical face: u along the face's "right" (seen from the front), v up
            right = np.cross(-n, np.array([0.0, 1.0, 0.0]))
            right /= np.linalg.norm(right)
            u, v = P @ right, P[:, 1]
        return np.stack([u, v], -1) / tile_m + offset

    def box(self, lo, hi, mat: int, skip_bottom: bool = False) -> None:
        """An axis-aligned box from corner ``lo`` to corner ``hi`` (world metres), outward faces."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        if np.any(hi - lo <= 0):
            return
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        faces = [  # CCW seen from outside
            ((x1, y0, z1), (x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (1, 0, 0)),
            ((x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0), (-1, 0, 0)),
            ((x0, y1, z1), (x1, y1, z1), (x1, y1, z0), (x0, y1, z0), (0, 1, 0)),
            ((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1), (0, -1, 0)),
            ((x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1), (0, 0, 1)),
            ((x1, y0, z0), (x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (0, 0, -1)),
        ]
        tile = self.materials[mat].tile_m
        off = self.rng.random(2)
        for *corners, n in faces:
            if skip_bottom and n == (0, -1, 0):
                continue
            P = np.array(corners, float)
            self.quad(*P, mat, uv=self._planar_uv(P, np.array(n, float), tile, off))

    def cylinder(
        self, base, radius: float, height: float, mat: int, segments: int = 16, cap_mat: int | None = None
    ) -> None:
        """A vertical cylinder standing on ``base`` (x, y, z), with top and bottom caps."""
        bx, by, bz = base
        tile = self.materials[mat].tile_m
        off = self.rng.random(2)
        a = np.linspace(0, 2 * np.pi, segments + 1)
        ring = np.stack([bx + radius * np.cos(a), np.zeros_like(a), bz - radius * np.sin(a)], -1)
        for i in range(segments):
            p0 = ring[i] + (0, by, 0)
            p1 = ring[i + 1] + (0, by, 0)
            p2 = p1 + (0, height, 0)
            p3 = p0 + (0, height, 0)
            u0, u1 = a[i] * radius / tile + off[0], a[i + 1] * radius / tile + off[0]
            v0, v1 = by / tile + off[1], (by + height) / tile + off[1]
            self.quad(p0, p1, p2, p3, mat, uv=((u0, v0), (u1, v0), (u1, v1), (u0, v1)))
        cm = mat if cap_mat is None else cap_mat
        ctile = self.materials[cm].tile_m
        for y, flip in ((by + height, False), (by, True)):
            c = np.array([bx, y, bz])
            tris, uvs = [], []
            for i in range(segments):
                q0, q1 = ring[i] + (0, y, 0), ring[i + 1] + (0, y, 0)
                tri = [c, q1, q0] if flip else [c, q0, q1]
                tris.append(tri)
                uvs.append([(p[0] / ctile, -p[2] / ctile) for p in tri])
            self._emit(np.array(tris), np.array(uvs), cm)

    def sphere(
        self, center, radius: float, mat: int, rings: int = 8, segments: int = 12, squash_y: float = 1.0
    ) -> None:
        """A UV sphere (optionally squashed vertically), texture wrapped by longitude/latitude."""
        c = np.asarray(center, float)
        tile = self.materials[mat].tile_m
        th = np.linspace(0, np.pi, rings + 1)
        ph = np.linspace(0, 2 * np.pi, segments + 1)
        P = (
            np.stack(
                [
                    np.sin(th)[:, None] * np.cos(ph)[None],
                    np.cos(th)[:, None] * np.ones_like(ph)[None] * squash_y,
                    -np.sin(th)[:, None] * np.sin(ph)[None],
                ],
                -1,
            )
            * radius
            + c
        )
        UV = np.stack(
            [
                np.broadcast_to(ph[None] * radius / tile, (rings + 1, segments + 1)),
                np.broadcast_to((np.pi - th)[:, None] * radius / tile, (rings + 1, segments + 1)),
            ],
            -1,
        )
        tris, uvs = [], []
        for i in range(rings):
            for j in range(segments):
                a, b, cc, d = (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)
                tris += [[P[a], P[b], P[cc]], [P[a], P[cc], P[d]]]
                uvs += [[UV[a], UV[b], UV[cc]], [UV[a], UV[cc], UV[d]]]
        self._emit(np.array(tris), np.array(uvs), mat)

    def build(self, scene_id: str, lighting: Lighting, tri_light: np.ndarray | None = None, **kw) -> Scene:
        corners = np.concatenate(self._v) if self._v else np.zeros((0, 3, 3), np.float32)
        T = len(corners)
        return Scene(
            scene_id=scene_id,
            vertices=corners.reshape(-1, 3).astype(np.float32),
            triangles=np.arange(3 * T, dtype=np.int32).reshape(T, 3),
            tri_material=np.asarray(self._mat, np.int32),
            corner_uv=np.concatenate(self._uv).astype(np.float32) if self._uv else np.zeros((0, 3, 2), np.float32),
            materials=self.materials,
            tri_light=np.full(T, -1, np.int32) if tri_light is None else tri_light,
            tri_object=np.asarray(self._obj, np.int32),
            lighting=lighting,
            **kw,
        )


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (T, 3) by the right-hand rule over each triangle's corners (zero for degenerate ones)."""
    v = vertices[triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(ln > 1e-12, n / np.maximum(ln, 1e-12), 0.0)


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    v = vertices[triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def assign_room_lights(scene_vertices: np.ndarray, triangles: np.ndarray, rooms: list[Room]) -> np.ndarray:
    """Index of the room whose light shines on each triangle's front side (-1 if none): the room that
    contains the centroid pushed 5 cm along the face normal (both sides tried, front first)."""
    c = scene_vertices[triangles].mean(1)
    n = triangle_normals(scene_vertices, triangles)
    out = np.full(len(triangles), -1, np.int32)
    for sign in (1.0, -1.0):
        p = c + sign * 0.05 * n
        for r in rooms:
            x0, z0, x1, z1 = r.rect
            inside = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 2] >= z0) & (p[:, 2] <= z1) & (out < 0)
            out[inside] = r.index
    return out
