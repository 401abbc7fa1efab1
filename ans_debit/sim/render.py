"""CPU ray-cast rendering of a ``Scene`` with open3d's ``RaycastingScene`` (Embree): RGB uint8 and depth.

One ray per pixel centre (``mapping.frames.pixel_rays``); depth is the camera-frame z of the first hit
(metres, 0 where a ray hits nothing). Colour per hit: nearest-texel albedo at the interpolated texture
coordinates, times the interpolated corner lighting, times the light's colour. Lighting is static, so it
is evaluated once per triangle corner at set-up: ambient + Lambertian from the triangle's room light with
1 / (1 + k d^2) fall-off (or the directional light), for both sides of the triangle (two-sided: a camera
sees the side its centre is on). The procedural builder tessellates faces to <= 1 m so this per-vertex
lighting stays smooth.

Where the time goes (``ans-debit bench sim``; 112 x 112 on the 2-core AMD EPYC here, random views): the
Embree cast about 1.1-1.3 ms a frame, the shading (a dozen gathers, ``np.take`` on contiguous per-triangle
tables, and element-wise numpy passes) 0.5 ms on a repeated view and about 0.75 ms inside a render of a
new view. A compiled one-pass shading (numba) measured 0.28 ms on a repeated view but the same frames/s end
to end (497 against 492 on 256 random views), so it is not kept (docs/sweeps.md, "The renderer").

Mipmaps (``mipmaps=True``, ``env.mipmaps``): each material's box-filtered halves, and per pixel the level
whose texels match the pixel's footprint (``_texture_level``); magnified pixels keep level 0, the texture
itself. Off by default: the shipped models were trained on nearest-texel images.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from mapping.frames import Pose2D, camera_to_world, focal_length_px, pixel_rays

from .camera import CameraConfig  # noqa: F401 (re-exported: the renderer's camera)
from .scene import Scene, triangle_normals


class Frame(tuple):
    """(rgb (H, W, 3) uint8, depth (H, W) float32 metres)."""

    __slots__ = ()

    def __new__(cls, rgb, depth):
        return super().__new__(cls, (rgb, depth))

    def __getnewargs__(self):  # copy and pickle call __new__ with these
        return (self[0], self[1])

    @property
    def rgb(self) -> np.ndarray:
        return self[0]

    @property
    def depth(self) -> np.ndarray:
        return self[1]


def _texels(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours -> (N,) uint32 atlas entries (RGB and a zero byte: one 4-byte texel each)."""
    rgba = np.concatenate([rgb, np.zeros((len(rgb), 1), np.uint8)], 1)
    return np.ascontiguousarray(rgba).view(np.uint32).reshape(-1)


class Renderer:
    """Renders one scene; create once per scene (it builds the BVH and packs the textures)."""

    def __init__(self, scene: Scene, nthreads: int = 0, mipmaps: bool = False):
        self.scene = scene
        self.nthreads = nthreads
        self.mipmaps = bool(mipmaps)
        """Sample minified textures from box-filtered mip levels (``_texture_level``); False: level 0 only."""
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(scene.vertices, np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(scene.triangles, np.uint32)),
        )
        # texture atlas: all materials flattened back to back
        sizes = [m.texture.shape[:2] for m in scene.materials]
        offs = np.cumsum([0] + [h * w for h, w in sizes])[:-1]
        self._atlas = _texels(np.concatenate([m.texture.reshape(-1, 3) for m in scene.materials]))
        T = len(scene.triangles)
        lt = scene.lighting
        # per-triangle tables, one row per triangle plus a last row for misses; contiguous so np.take is fast
        cu = np.concatenate([scene.corner_uv, np.zeros((1, 3, 2), np.float32)]).astype(np.float32)
        # u and v at corner 0 and their increments towards corners 1 and 2: six 1-D arrays
        self._uvt = [
            np.ascontiguousarray(x)
            for x in (
                cu[:, 0, 0],
                cu[:, 0, 1],
                cu[:, 1, 0] - cu[:, 0, 0],
                cu[:, 1, 1] - cu[:, 0, 1],
                cu[:, 2, 0] - cu[:, 0, 0],
                cu[:, 2, 1] - cu[:, 0, 1],
            )
        ]
        mat = np.concatenate([scene.tri_material, [0]])
        mh = np.array([s[0] for s in sizes], np.float32)
        mw = np.array([s[1] for s in sizes], np.float32)
        self._mh, self._mw = mh[mat], mw[mat]
        self._mh1, self._mw1 = self._mh - 1, self._mw - 1
        self._mwi = self._mw.astype(np.int64)
        self._moff = offs[mat].astype(np.int64)
        # the texture tables above are indexed per pixel by "tq": the triangle (level 0), or with mipmaps
        # triangle * n_levels + level, into tables of every triangle's material at every level
        self._n_levels = 1
        # Lighting is static, so it is evaluated once per triangle corner, for both sides of each triangle
        # (two-sided Lambert), and interpolated per pixel like the texture coordinates.
        V = scene.vertices.astype(np.float64)
        normal = triangle_normals(V, scene.triangles)
        corners = V[scene.triangles]  # (T, 3, 3)
        has_pt = (scene.tri_light >= 0) & (scene.tri_light < len(lt.positions))
        li = np.where(has_pt, scene.tri_light, 0)
        lcol = np.ones((T + 1, 3), np.float32)
        shade = np.zeros((2, T + 1, 3), np.float32)  # (side: 0 front / 1 back, triangle, corner)
        dirl = np.asarray(lt.directional, np.float64)
        dirl = dirl / np.linalg.norm(dirl)
        lam_dir = np.abs(normal @ dirl) * lt.directional_strength  # (T,)
        for side, sgn in ((0, 1.0), (1, -1.0)):
            lam = np.repeat(lam_dir[:, None], 3, 1)
            if len(lt.positions):
                L = lt.positions[li][:, None, :].astype(np.float64) - corners  # (T, 3, 3)
                d2 = (L * L).sum(-1)
                ndl = sgn * np.einsum("tk,tck->tc", normal, L)
                lam_pt = np.maximum(ndl, 0.0) / (np.sqrt(np.maximum(d2, 1e-6)) * (1.0 + lt.falloff_per_m2 * d2))
                lam = np.where(has_pt[:, None], lam_pt, lam)
            shade[side, :T] = lt.ambient + lam
        if len(lt.positions):
            lcol[:T] = np.where(has_pt[:, None], lt.colors[li], 1.0)
        # flattened (side * (T + 1) + triangle) tables, one per corner
        # corner 0 and the increments towards corners 1 and 2, like the texture coordinates
        self._shade = [
            np.ascontiguousarray(x.reshape(-1))
            for x in (shade[:, :, 0], shade[:, :, 1] - shade[:, :, 0], shade[:, :, 2] - shade[:, :, 0])
        ]
        self._lcol = lcol
        self._plane_n = np.concatenate([normal, np.zeros((1, 3))]).astype(np.float64)  # (T + 1, 3)
        self._plane_c = np.concatenate([np.einsum("tk,tk->t", normal, corners[:, 0]), [0.0]])
        self._miss = T
        self._corner_color = None
        if scene.corner_color is not None:
            self._corner_color = np.concatenate([scene.corner_color.reshape(T, 9), np.zeros((1, 9))]).astype(np.float32)
        self._rays_cache: dict = {}
        if self.mipmaps:
            self._mip_tables(scene, mat, sizes)

    def _mip_tables(self, scene: Scene, mat: np.ndarray, sizes: list) -> None:
        """Mip levels of every material (each half the last, area-averaged: ``cv2.INTER_AREA``) appended to the
        atlas after level 0, the (triangle, level) texture tables, and each triangle's texel density."""
        import cv2

        levels = []
        for m in scene.materials:
            lv = [m.texture]
            while min(lv[-1].shape[:2]) > 1:
                h, w = lv[-1].shape[:2]
                lv.append(cv2.resize(lv[-1], (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA))
            levels.append(lv)
        L = max(len(lv) for lv in levels)
        n_mat = len(levels)
        lh, lw, loff = (
            np.zeros((n_mat, L), np.float32),
            np.zeros((n_mat, L), np.float32),
            np.zeros((n_mat, L), np.int64),
        )
        chunks, at = [self._atlas], len(self._atlas)
        for k, lv in enumerate(levels):
            for j in range(L):
                img = lv[min(j, len(lv) - 1)]
                lh[k, j], lw[k, j] = img.shape[:2]
                if j == 0:
                    continue  # level 0 stays where it is (offsets below)
                if j < len(lv):
                    chunks.append(_texels(img.reshape(-1, 3)))
                    loff[k, j] = at
                    at += len(chunks[-1])
                else:
                    loff[k, j] = loff[k, len(lv) - 1]
        loff[:, 0] = np.cumsum([0] + [h * w for h, w in sizes])[:-1]
        self._atlas = np.ascontiguousarray(np.concatenate(chunks))
        self._mh, self._mw = lh[mat].reshape(-1), lw[mat].reshape(-1)
        self._mh1, self._mw1 = self._mh - 1, self._mw - 1
        self._mwi = self._mw.astype(np.int64)
        self._moff = loff[mat].reshape(-1)
        self._n_levels = L
        self._tri_levels = np.array([len(lv) for lv in levels], np.int64)[mat]
        # texels per metre of each triangle at level 0: sqrt(texel area / world area)
        V = scene.vertices.astype(np.float64)[scene.triangles]
        world = 0.5 * np.linalg.norm(np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]), axis=1)
        hw = np.array(sizes, np.float64)[scene.tri_material]  # (T, 2): rows, columns of level 0
        uv = scene.corner_uv.astype(np.float64) * hw[:, None, ::-1]
        e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        texel = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        self._texel_density = np.concatenate([np.sqrt(texel / np.maximum(world, 1e-12)), [0.0]]).astype(np.float32)
        self._plane_n32 = self._plane_n.astype(np.float32)

    def _texture_level(self, prim, t, dirs, hit, f_px: float) -> np.ndarray:
        """Per pixel, the mip level whose texels match the pixel's footprint on the surface: the footprint is
        depth / focal length (a pixel's width on the plane at that depth), widened by the surface's
        obliquity to the ray as sqrt(1 / |cos|) (isotropic: the geometric mean of the stretched and the
        unstretched axis, cos clamped at 0.05); level round(log2(footprint x texel density)), clipped to the
        material's levels. Level 0 (every magnified pixel) is the texture itself."""
        d = dirs.reshape(-1, 3)
        n = np.take(self._plane_n32, prim, axis=0)
        cos = np.abs(n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1] + n[:, 2] * d[:, 2])
        cos /= np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        # log2(footprint x density) = log2(t x density / f) - log2(max(cos, 0.05)) / 2, in float32
        x = t.reshape(-1).astype(np.float32) * np.take(self._texel_density, prim) * np.float32(1.0 / f_px)
        with np.errstate(divide="ignore"):
            lam = np.log2(x) - np.float32(0.5) * np.log2(np.maximum(cos, np.float32(0.05)))
        lvl = np.clip(np.floor(lam + np.float32(0.5)), 0, np.take(self._tri_levels, prim) - 1).astype(np.int64)
        lvl[~hit] = 0
        return lvl

    def _cam_rays(self, camera: CameraConfig) -> np.ndarray:
        key = (camera.width_px, camera.height_px, camera.hfov_deg)
        if key not in self._rays_cache:
            self._rays_cache[key] = pixel_rays(*key).astype(np.float32)
        return self._rays_cache[key]

    def _cam_rays_h(self, camera: CameraConfig) -> np.ndarray:
        key = ("h", camera.width_px, camera.height_px, camera.hfov_deg)
        if key not in self._rays_cache:
            d = self._cam_rays(camera)
            self._rays_cache[key] = np.concatenate([d, np.ones((len(d), 1), np.float32)], 1)
        return self._rays_cache[key]

    def camera_pose(self, pose: Pose2D, camera: CameraConfig, pitch_deg: float | None = None) -> np.ndarray:
        """4x4 camera-to-world transform of the agent camera at ``pose``."""
        pitch = camera.pitch_deg if pitch_deg is None else pitch_deg
        return camera_to_world(pose.x, pose.z, pose.yaw, camera.height_m, np.radians(pitch), self.scene.floor_y)

    def render(self, pose: Pose2D, camera: CameraConfig = CameraConfig(), pitch_deg: float | None = None) -> Frame:
        """RGB and depth of the agent camera at ``pose``."""
        return self.render_batch_T(self.camera_pose(pose, camera, pitch_deg)[None], camera)[0]

    def render_T(self, T_wc: np.ndarray, camera: CameraConfig = CameraConfig()) -> Frame:
        """RGB and depth for a camera-to-world transform ``T_wc`` (4x4, OpenCV camera axes)."""
        return self.render_batch_T(np.asarray(T_wc)[None], camera)[0]

    def render_batch(self, poses: list[Pose2D], camera: CameraConfig = CameraConfig()) -> list[Frame]:
        return self.render_batch_T(np.stack([self.camera_pose(p, camera) for p in poses]), camera)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict:
        """Raw ray cast: (N, 3) origins and directions -> open3d's result dict as numpy arrays."""
        rays = np.concatenate([origins, dirs], -1).astype(np.float32)
        out = self._rc.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
        return {k: v.numpy() for k, v in out.items()}

    def render_batch_T(self, T_wc: np.ndarray, camera: CameraConfig = CameraConfig()) -> list[Frame]:
        """Render B views: ``T_wc`` (B, 4, 4) -> B frames."""
        B = len(T_wc)
        H, W = camera.height_px, camera.width_px
        rays, t, prim, bary, hit, back = self._hits(T_wc, camera)
        tq = prim
        if self.mipmaps:
            f_px = focal_length_px(camera.width_px, camera.hfov_deg)
            tq = prim * self._n_levels + self._texture_level(prim, t, rays[..., 3:], hit, f_px)
        rgb = self._colours(prim, bary, hit, back, tq)
        rgb = rgb.reshape(B, H, W, 3)
        depth = t.reshape(B, H, W)
        return [Frame(rgb[i], depth[i]) for i in range(B)]

    def _hits(self, T_wc: np.ndarray, camera: CameraConfig) -> tuple:
        """The cast of B views' pixel rays: (rays (B, N, 6), depth t (B, N), 0 where nothing is hit; the
        triangle hit per pixel (misses: the extra last row); barycentrics (B N, 2); hit mask (B N,); per view
        and triangle, whether the camera sees its back (B, T + 1))."""
        B = len(T_wc)
        o = T_wc[:, :3, 3].astype(np.float32)  # (B, 3)
        # rays = [o, R @ d] for every pixel direction d, as one matmul: [d, 1] @ [[R^T, 0], [0, o]]
        M = np.zeros((B, 4, 6), np.float32)
        M[:, :3, 3:] = T_wc[:, :3, :3].transpose(0, 2, 1)
        M[:, 3, :3] = o
        cam_h = self._cam_rays_h(camera)
        rays = np.matmul(cam_h[None], M)  # (B, N, 6)
        res = self._rc.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
        t = res["t_hit"].numpy().reshape(B, -1)
        prim = res["primitive_ids"].numpy().reshape(-1).astype(np.int64)
        bary = res["primitive_uvs"].numpy().reshape(-1, 2)
        hit = np.isfinite(t).reshape(-1)
        miss = ~hit
        prim[miss] = self._miss
        t.reshape(-1)[miss] = 0.0
        # the side of each triangle that each camera sees (per view, per triangle: one small matmul)
        back = (o.astype(np.float64) @ self._plane_n.T - self._plane_c) < 0  # (B, T + 1)
        return rays, t, prim, bary, hit, back

    def _colours(self, prim, bary, hit, back, tq=None) -> np.ndarray:
        """(N, 3) uint8 colours of the pixels' hits (``prim``, barycentric ``bary``; misses black), from the
        per-triangle tables (the texture's by ``tq``, the triangle or its mip level's row; default ``prim``):
        a dozen gathers and element-wise passes."""
        tq = prim if tq is None else tq
        B = len(back)
        T = self._miss
        take = np.take
        a, b = np.ascontiguousarray(bary[:, 0]), np.ascontiguousarray(bary[:, 1])
        u0, v0, u1, v1, u2, v2 = (take(x, prim) for x in self._uvt)
        u = u0 + a * u1 + b * u2
        v = v0 + a * v1 + b * v2
        u -= np.floor(u)
        v -= np.floor(v)
        mh, mw = take(self._mh, tq), take(self._mw, tq)
        tx = np.minimum(u * mw, take(self._mw1, tq)).astype(np.int64)
        ty = np.minimum((1.0 - v) * mh, take(self._mh1, tq)).astype(np.int64)
        texel = take(self._atlas, take(self._moff, tq) + ty * take(self._mwi, tq) + tx)
        albedo = texel.view(np.uint8).reshape(-1, 4)[:, :3]
        n = len(prim) // B
        side = take(back.reshape(-1), prim + np.repeat(np.arange(B) * (T + 1), n)) if B > 1 else take(back[0], prim)
        sidx = prim + side * (T + 1)
        s0, ds1, ds2 = (take(x, sidx) for x in self._shade)
        sh = s0 + a * ds1 + b * ds2
        shade = take(self._lcol, prim, axis=0) * sh[:, None]
        if self._corner_color is not None:
            cc = take(self._corner_color, prim, axis=0)
            shade *= cc[:, 0:3] * (1.0 - a - b)[:, None] + cc[:, 3:6] * a[:, None] + cc[:, 6:9] * b[:, None]
        rgb = np.minimum(albedo * shade, 255.0).astype(np.uint8)
        rgb[~hit] = 0
        return rgb
