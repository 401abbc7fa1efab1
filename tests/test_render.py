import math

import numpy as np

from ans_debit.sim.render import CameraConfig, Renderer
from mapping.frames import Pose2D, camera_to_world


def test_depth_matches_analytic_plane(empty_room):
    r = Renderer(empty_room)
    # room inner x in [0, 6]; stand at x = 2 looking along -X (yaw = +90 deg) at the wall x = 0
    f = r.render(Pose2D(2.0, 2.0, math.pi / 2))
    assert f.rgb.shape == (112, 112, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (112, 112) and f.depth.dtype == np.float32
    # the central pixels see the wall 2 m away; depth is the z distance, so the whole wall row is 2 m
    assert np.allclose(f.depth[50:62, 20:92], 2.0, atol=1e-3)
    # floor pixels at the bottom: depth = height / tan(angle below the axis), per-pixel check
    fpx = 56.0
    v = 111
    ang = math.atan((v + 0.5 - 56) / fpx)
    assert math.isclose(float(f.depth[v, 56]), 1.25 / math.tan(ang), rel_tol=1e-3)


def test_pitch_and_camera_height_change_the_view(empty_room):
    r = Renderer(empty_room)
    p = Pose2D(3.0, 2.0, 0.0)
    level = r.render(p).depth
    up = r.render(p, pitch_deg=30.0).depth
    low = r.render(p, CameraConfig(height_m=0.5)).depth
    assert not np.allclose(level, up) and not np.allclose(level, low)
    # looking 30 deg up at the ceiling 1.45 m above the camera: the top-centre pixel hits the ceiling
    T = camera_to_world(3.0, 2.0, 0.0, 1.25, math.radians(30))
    res = r.cast(T[None, :3, 3], (T[:3, :3] @ np.array([0, -1.0, 1.0]))[None])
    assert math.isclose(float(res["t_hit"][0]) * math.sqrt(2) * math.sin(math.radians(75)), 1.45, rel_tol=1e-3)


def test_fov_scales_the_image(empty_room):
    r = Renderer(empty_room)
    p = Pose2D(3.0, 3.5, 0.0)  # facing the wall z = 0, 3.5 m away
    wide = r.render(p, CameraConfig(hfov_deg=90)).depth
    narrow = r.render(p, CameraConfig(hfov_deg=40, width_px=64, height_px=48)).depth
    assert narrow.shape == (48, 64)
    assert np.allclose(narrow[20:28, 28:36], 3.5, atol=1e-3) and np.allclose(wide[54:58, 54:58], 3.5, atol=1e-3)


def test_render_is_deterministic_and_batch_equals_single(apartment):
    r = Renderer(apartment)
    pts = apartment.navgrid.sample_navigable(np.random.default_rng(0), 3)
    poses = [Pose2D(p[0], p[1], 0.5 * i) for i, p in enumerate(pts)]
    a = r.render_batch(poses)
    for p, f in zip(poses, a):
        g = r.render(p)
        assert np.array_equal(f.rgb, g.rgb) and np.array_equal(f.depth, g.depth)
    assert np.array_equal(Renderer(apartment).render(poses[0]).rgb, a[0].rgb)


def test_apartment_views_are_textured_and_lit(apartment):
    r = Renderer(apartment)
    pts = apartment.navgrid.sample_navigable(np.random.default_rng(5), 10)
    for p in pts:
        f = r.render(Pose2D(p[0], p[1], 0.0))
        assert (f.depth > 0).all()  # closed apartment: every ray hits something
        assert f.rgb.std() > 10  # not a flat colour
        # detail at the patch scale: most 16x16 patches have texture
        patches = f.rgb.reshape(7, 16, 7, 16, 3).std(axis=(1, 3)).mean(-1)
        assert (patches > 2).mean() > 0.6


def _views(scene, n, seed):
    rng = np.random.default_rng(seed)
    pts = scene.navgrid.sample_navigable(rng, n)
    out = []
    for p in pts:
        out.append((Pose2D(float(p[0]), float(p[1]), float(rng.uniform(-np.pi, np.pi))), float(rng.uniform(-35, 35))))
    return out


def test_mip_levels_are_box_filtered_halves_of_each_texture(apartment):
    r = Renderer(apartment, mipmaps=True)
    m = apartment.materials[0]
    tex = m.texture.astype(np.float64)
    h, w = tex.shape[:2]
    tri = int(np.nonzero(apartment.tri_material == 0)[0][0])
    L = r._n_levels
    for j in (1, 2):
        q = tri * L + j
        assert (r._mh[q], r._mw[q]) == (h // 2**j, w // 2**j)
        lvl = (
            r._atlas[r._moff[q] : r._moff[q] + (h // 2**j) * (w // 2**j)]
            .view(np.uint8)
            .reshape(h // 2**j, w // 2**j, 4)
        )
        k = 2**j  # the reference: the mean of each k x k block of level 0
        ref = tex[: h // k * k, : w // k * k].reshape(h // k, k, w // k, k, 3).mean((1, 3))
        assert np.abs(lvl[..., :3] - ref).max() <= 1.0
    q0 = tri * L
    assert r._moff[q0] == Renderer(apartment)._moff[tri]  # level 0 is the texture itself, where it was


def test_mip_level_follows_the_pixel_footprint_on_a_wall(empty_room):
    """Facing a wall d metres away: the centre pixel's footprint is d / f metres, so its level is
    round(log2(d / f x texels per metre)); near walls keep level 0 and render exactly as without mipmaps."""
    import math

    r = Renderer(empty_room, mipmaps=True)
    f = 56.0 / math.tan(math.radians(79.0 / 2))  # the default camera: 112 px, HFOV 79 deg
    for d in (0.3, 1.0, 1.74, 3.47, 5.5):  # levels 0, 0, 1 (log2 = 0.7), 2 (1.7), 2
        T = camera_to_world(d, 2.0, math.pi / 2, 1.25, 0.0)  # looking along -X at the wall x = 0
        res = r.cast(T[None, :3, 3], (T[:3, :3] @ np.array([0.0, 0.0, 1.0]))[None])
        prim = res["primitive_ids"].astype(np.int64)
        lvl = r._texture_level(prim, res["t_hit"], (T[:3, :3] @ np.array([0.0, 0.0, 1.0]))[None], np.array([True]), f)
        density = r._texel_density[prim[0]]
        want = min(max(int(math.floor(math.log2(d / f * density) + 0.5)), 0), r._tri_levels[prim[0]] - 1)
        assert int(lvl[0]) == want, (d, density)
    close = Pose2D(0.25, 2.0, math.pi / 2)  # 0.25 m from the wall: magnified, level 0 everywhere on it
    a, b = Renderer(empty_room).render(close), r.render(close)
    assert np.array_equal(a.depth, b.depth)
    centre = (slice(40, 72), slice(40, 72))
    assert np.array_equal(a.rgb[centre], b.rgb[centre])


def test_mipmaps_reduce_the_shimmer_of_distant_textures(apartment):
    """A 1 cm step changes a nearest-texel view of distant texture a lot (aliasing) and a mipmapped one less:
    over 12 views, the mean frame-to-frame change is lower with mipmaps in most views and on average."""
    r0, rm = Renderer(apartment), Renderer(apartment, mipmaps=True)
    rng = np.random.default_rng(0)
    ch0, chm = [], []
    for p in apartment.navgrid.sample_navigable(rng, 12):
        yaw = float(rng.uniform(-np.pi, np.pi))
        a, b = Pose2D(float(p[0]), float(p[1]), yaw), Pose2D(float(p[0]) + 0.01, float(p[1]) + 0.01, yaw + 0.003)
        for r, acc in ((r0, ch0), (rm, chm)):
            acc.append(np.abs(r.render(a).rgb.astype(float) - r.render(b).rgb).mean())
    ch0, chm = np.array(ch0), np.array(chm)
    assert chm.mean() < 0.9 * ch0.mean() and (chm < ch0).mean() >= 0.75, (ch0, chm)
