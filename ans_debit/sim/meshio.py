"""Bring your own scene: triangle meshes (.glb / .gltf / .obj / .ply) and ROS map_server floor plans.

Meshes are read with trimesh (the whole scene graph, node transforms applied). Colour comes from the
material's base-colour texture sampled at the mesh's UVs, else its base colour / diffuse colour, else
vertex colours, else light grey. ``up`` names the file's up axis: ``y`` (the glTF convention) keeps
coordinates; ``z`` maps file (x, y, z) to world (x, z, -y) so that file +Z becomes world +Y. ``scale``
multiplies all coordinates (e.g. 0.001 for millimetres). The floor is the height with the largest area
of upward-facing surface (or the highest floor below ``start`` when given), and the navigable grid is
derived from the geometry by ``navgrid.navgrid_from_scene``.

ROS maps: ``map.yaml`` (``image``, ``resolution``, ``origin``, ``negate``, ``occupied_thresh``,
``free_thresh``) and its PGM/PNG image. Occupied cells become wall boxes ``wall_height_m`` high (merged
along rows), free and occupied cells get a floor, unknown cells get none. The ROS map frame (x right,
y up, z up out of the plan) maps to the world as (x, y) -> (X, -Z).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import textures as tx
from .scene import Lighting, MeshBuilder, Scene, triangle_areas, triangle_normals

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")
MAP_SUFFIXES = (".yaml", ".yml")


class SceneLoadError(ValueError):
    """A scene file could not be read or makes no usable scene (the message says why and what to do)."""


def _material_texture(visual) -> tuple[np.ndarray | None, np.ndarray]:
    """(texture image (H, W, 3) uint8 or None, base colour (3,) float in [0, 1]) of a trimesh visual."""
    mat = getattr(visual, "material", None)
    base = np.array([0.8, 0.8, 0.8], np.float32)
    img = None
    if mat is not None:
        for attr in ("baseColorFactor", "diffuse", "main_color"):
            c = getattr(mat, attr, None)
            if c is not None:
                c = np.asarray(c, np.float32).reshape(-1)[:3]
                base = c / 255.0 if c.max() > 1.0 else c
                break
        for attr in ("baseColorTexture", "image"):
            im = getattr(mat, attr, None)
            if im is not None:
                img = np.asarray(im.convert("RGB"), np.uint8)
                break
    return img, base


def load_mesh(
    path: str | Path,
    up: str = "y",
    scale: float = 1.0,
    start: tuple[float, float, float] | None = None,
    floor_y: float | None = None,
) -> Scene:
    """Read a mesh file into a ``Scene`` (see the module docstring). ``start`` is a world point (x, y, z)."""
    path = Path(path)
    if not path.is_file():
        raise SceneLoadError(f"scene file '{path}' does not exist; give the path to a .glb/.gltf/.obj/.ply file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SceneLoadError(
            f"scene file '{path}' has suffix '{path.suffix}'; supported: {', '.join(MESH_SUFFIXES)}"
            f" meshes and ROS map .yaml files"
        )
    if up not in ("y", "z"):
        raise SceneLoadError(f"--up must be 'y' or 'z', not '{up}'")
    if not (scale > 0 and math.isfinite(scale)):
        raise SceneLoadError(f"scale must be a positive number, not {scale}")
    meshes = _read_meshes(path)
    rng = np.random.default_rng(0)
    b = MeshBuilder(rng)
    all_corners, all_uv, all_mat, all_cc = [], [], [], []
    any_vc = False
    for v, f, vis in meshes:
        if up == "z":
            v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], -1)
        v = v * scale
        corners = v[f]
        m, uvc, cc, coloured = _appearance(b, vis, v, f)
        any_vc = any_vc or coloured
        all_corners.append(corners.astype(np.float32))
        all_uv.append(uvc.astype(np.float32))
        all_mat.append(np.full(len(f), m, np.int32))
        all_cc.append(cc)
    corners = np.concatenate(all_corners)
    bad = ~np.isfinite(corners).all(axis=(1, 2))
    if bad.any():
        raise SceneLoadError(
            f"'{path}' has {int(bad.sum())} of {len(corners)} triangles with non-finite vertex coordinates "
            f"(NaN or inf); repair the mesh (e.g. drop those faces) and try again"
        )
    T = len(corners)
    scene = Scene(
        scene_id=str(path),
        vertices=corners.reshape(-1, 3),
        triangles=np.arange(3 * T, dtype=np.int32).reshape(T, 3),
        tri_material=np.concatenate(all_mat),
        corner_uv=np.concatenate(all_uv),
        materials=b.materials,
        tri_light=np.full(T, -1, np.int32),
        lighting=Lighting(ambient=0.6, directional_strength=0.45),
        corner_color=np.concatenate(all_cc) if any_vc else None,
        meta={"source": str(path), "up": up, "scale": scale},
    )
    scene.floor_y = float(floor_y) if floor_y is not None else detect_floor(scene, start)
    scene.meta["floor_y"] = scene.floor_y
    return scene


def _read_meshes(path: Path) -> list[tuple[np.ndarray, np.ndarray, object]]:
    """Every triangle mesh of the file's scene graph: (vertices in the file's world frame, faces, visual)."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        raise SceneLoadError(f"could not read '{path}' as a mesh ({type(e).__name__}: {e})") from None
    meshes = []
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        g = loaded.geometry[geom_name]
        if not hasattr(g, "faces") or len(g.faces) == 0:
            continue
        v = trimesh.transformations.transform_points(np.asarray(g.vertices, float), transform)
        meshes.append((v, np.asarray(g.faces, np.int64), g.visual))
    if not meshes:
        raise SceneLoadError(f"'{path}' holds no triangles")
    return meshes


def _white() -> np.ndarray:
    return np.full((1, 1, 3), 255, np.uint8)


def _appearance(b: MeshBuilder, vis, v: np.ndarray, f: np.ndarray):
    """One mesh's look: (its material in ``b``, corner UVs, corner colours, whether the colours are the
    file's): vertex or face colours on a white material, else the texture (with UVs) times the base
    colour, else the base colour alone."""
    kind = getattr(vis, "kind", None)
    uv = getattr(vis, "uv", None)
    no_uv = np.zeros((len(f), 3, 2), np.float32)
    if kind == "vertex" and getattr(vis, "vertex_colors", None) is not None:
        vc = np.asarray(vis.vertex_colors, np.float32)[:, :3] / 255.0
        return b.material(f"vc{len(b.materials)}", _white(), 1.0), no_uv, vc[f], True
    if kind == "face" and getattr(vis, "face_colors", None) is not None:
        fc = np.asarray(vis.face_colors, np.float32)[:, :3] / 255.0
        return b.material(f"fc{len(b.materials)}", _white(), 1.0), no_uv, np.repeat(fc[:, None], 3, 1), True
    cc = np.ones((len(f), 3, 3), np.float32)
    img, base = _material_texture(vis)
    if img is not None and uv is not None and len(uv) == len(v):
        tex = np.clip(img.astype(np.float32) * base[None, None], 0, 255).astype(np.uint8)
        return b.material(f"tex{len(b.materials)}", tex, 1.0), np.asarray(uv, np.float32)[f], cc, False
    col = np.clip(base * 255 + 0.5, 0, 255).astype(np.uint8)[None, None]
    return b.material(f"col{len(b.materials)}", col, 1.0), no_uv, cc, False


def detect_floor(scene: Scene, start: tuple[float, float, float] | None = None, bin_m: float = 0.05) -> float:
    """Floor height: among upward-facing triangles, the 5 cm height bin with the most area (or, given a
    ``start`` point, the highest such bin at most 0.5 m below it holding >= 5% of the top bin's area)."""
    n = triangle_normals(scene.vertices.astype(np.float64), scene.triangles)
    a = triangle_areas(scene.vertices.astype(np.float64), scene.triangles)
    up = (n[:, 1] > 0.9) & (a > 0)
    if not np.any(up):
        raise SceneLoadError(
            f"scene '{scene.scene_id}' has no upward-facing surface to stand on; check --up (y or z) for this file"
        )
    y = scene.vertices[scene.triangles[up]].mean(1)[:, 1]
    w = a[up]
    lo = y.min()
    idx = np.floor((y - lo) / bin_m).astype(int)
    hist = np.bincount(idx, weights=w)
    if start is not None:
        cand = [
            k
            for k in range(len(hist))
            if hist[k] >= 0.05 * hist.max()
            and lo + (k + 0.5) * bin_m <= start[1] + 0.1
            and lo + (k + 0.5) * bin_m >= start[1] - 2.0
        ]
        if not cand:
            raise SceneLoadError(f"no floor found below the start point {start} in '{scene.scene_id}'")
        k = max(cand)
    else:
        k = int(np.argmax(hist))
    sel = idx == k
    return float(np.average(y[sel], weights=w[sel]))


def _parse_map_yaml(path: Path) -> dict:
    import yaml

    try:
        meta = yaml.safe_load(path.read_text())
    except Exception as e:
        raise SceneLoadError(f"could not parse ROS map file '{path}' ({e})") from None
    if not isinstance(meta, dict):
        raise SceneLoadError(f"ROS map file '{path}' is not a YAML mapping")
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise SceneLoadError(
            f"ROS map file '{path}' lacks {', '.join(missing)}; a map_server map.yaml names "
            f"image, resolution and origin"
        )
    return meta


def _map_numbers(meta: dict, path: Path) -> tuple[float, float, float, int, float, float]:
    """(resolution, origin x, origin y, negate, occupied_thresh, free_thresh), each checked. A negative
    resolution would mirror the map, so it is refused like zero."""

    def num(key, value):
        if isinstance(value, bool):
            raise SceneLoadError(f"ROS map file '{path}': '{key}' must be a number, not {value!r}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise SceneLoadError(f"ROS map file '{path}': '{key}' must be a number, not {value!r}") from None
        if not math.isfinite(v):
            raise SceneLoadError(f"ROS map file '{path}': '{key}' must be finite, not {value!r}")
        return v

    res = num("resolution", meta["resolution"])
    if res <= 0:
        raise SceneLoadError(
            f"ROS map file '{path}': resolution {meta['resolution']!r} must be positive (metres per pixel)"
        )
    origin = meta["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) not in (2, 3):
        raise SceneLoadError(f"ROS map file '{path}': origin must be [x, y, yaw], not {origin!r}")
    ox, oy = num("origin[0]", origin[0]), num("origin[1]", origin[1])
    if len(origin) == 3 and abs(num("origin[2]", origin[2])) > 1e-9:
        raise SceneLoadError(
            f"ROS map file '{path}': a rotated origin (yaw {origin[2]}) is not supported; use a map with yaw 0"
        )
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise SceneLoadError(f"ROS map file '{path}': negate must be 0 or 1, not {negate!r}")
    occ_t = num("occupied_thresh", meta.get("occupied_thresh", 0.65))
    free_t = num("free_thresh", meta.get("free_thresh", 0.196))
    if not 0.0 <= free_t < occ_t <= 1.0:
        raise SceneLoadError(
            f"ROS map file '{path}': thresholds need 0 <= free_thresh < occupied_thresh <= 1, not {free_t} and {occ_t}"
        )
    return res, ox, oy, int(negate), occ_t, free_t


def load_ros_map(path: str | Path, wall_height_m: float = 2.5, seed: int = 0) -> Scene:
    """A ROS map_server occupancy map as a scene: walls extruded from occupied cells (module docstring)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise SceneLoadError(f"map file '{path}' does not exist; give the path to a ROS map_server map.yaml")
    meta = _parse_map_yaml(path)
    res, ox, oy, negate, occ_t, free_t = _map_numbers(meta, path)
    if not isinstance(meta["image"], str) or not meta["image"].strip():
        raise SceneLoadError(f"ROS map file '{path}': 'image' must name the map's image file, not {meta['image']!r}")
    img_path = (path.parent / meta["image"]).resolve()
    if not img_path.is_file():
        raise SceneLoadError(f"the map image '{img_path}' named by '{path}' does not exist")
    img = cv2.imread(str(img_path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise SceneLoadError(f"could not read the map image '{img_path}' named by '{path}' (not a PGM/PNG image?)")
    p = img.astype(np.float32) / 255.0
    occ_prob = p if negate else 1.0 - p
    occupied = occ_prob > occ_t
    free = occ_prob < free_t
    known = occupied | free
    if not occupied.any() or not free.any():
        raise SceneLoadError(f"map '{path}' has no occupied or no free cells at the given thresholds")
    rng = np.random.default_rng(seed)
    b = MeshBuilder(rng)
    m_wall = b.material("wall", tx.wallpaper(rng, 512), 3.0)
    m_floor = b.material("floor", tx.wood(rng, 512), 4.0)
    m_ceil = b.material("ceiling", tx.plaster(rng, 256), 2.0)
    extrude_occupancy(b, occupied, known, res, ox, oy, wall_height_m, (m_wall, m_floor, m_ceil))
    if not b._v:
        raise SceneLoadError(f"map '{path}' produced no geometry")
    scene = b.build(
        str(path),
        Lighting(ambient=0.55, directional_strength=0.5),
        meta={"source": str(path), "kind": "ros_map", "resolution": res, "wall_height_m": wall_height_m},
    )
    scene.floor_y = 0.0
    return scene


def extrude_occupancy(
    b: MeshBuilder,
    occupied: np.ndarray,
    known: np.ndarray,
    res: float,
    ox: float,
    oy: float,
    wall_height_m: float,
    materials: tuple[int, int, int],
) -> None:
    """Extrude an occupancy image into ``b``, as ``load_ros_map`` does: occupied pixels become wall boxes
    ``wall_height_m`` high, known pixels (free or occupied) a floor slab and a ceiling slab; runs along rows
    and identical runs over consecutive rows are merged into one box. Row 0 is the image's top (ROS map
    convention), pixel (col, row) spans ROS (ox + col * res, oy + (H - row) * res) downwards, and ROS (x, y)
    is world (X, -Z). ``materials``: (wall, floor, ceiling)."""
    H = occupied.shape[0]
    m_wall, m_floor, m_ceil = materials

    def world(col, row):  # image pixel corner -> world (X, Z)
        x = ox + col * res
        y = oy + (H - row) * res
        return x, -y

    for rows_mask, mat, y0, y1 in (
        (occupied, m_wall, 0.0, wall_height_m),
        (known, m_floor, -0.05, 0.0),
        (known, m_ceil, wall_height_m, wall_height_m + 0.05),
    ):
        open_runs: dict[tuple[int, int], int] = {}
        for r in range(H + 1):
            runs = set()
            if r < H:
                row = rows_mask[r]
                d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
                starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
                runs = set(zip(starts.tolist(), ends.tolist()))
            for run in list(open_runs):
                if run not in runs:
                    r0 = open_runs.pop(run)
                    xa, za = world(run[0], r)
                    xb, zb = world(run[1], r0)
                    b.box((min(xa, xb), y0, min(za, zb)), (max(xa, xb), y1, max(za, zb)), mat)
            for run in runs:
                open_runs.setdefault(run, r)


def load_scene_file(
    path: str | Path, up: str = "y", scale: float = 1.0, start: tuple[float, float, float] | None = None
) -> Scene:
    """A mesh or a ROS map by file suffix."""
    path = Path(path)
    if path.suffix.lower() in MAP_SUFFIXES:
        return load_ros_map(path)
    return load_mesh(path, up=up, scale=scale, start=start)
