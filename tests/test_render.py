import math

import numpy as np
import pytest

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


@pytest.mark.parametrize("kind", ["apartment", "corner colours", "glb"])
def test_compiled_shading_equals_numpy_shading_bit_for_bit(kind, apartment, empty_room):
    """The numba pass (ans_debit.sim._shading) against the numpy one, the reference that the models were
    trained on: every pixel of every view, pitched and level, single and batched, two cameras."""
    pytest.importorskip("numba")
    import dataclasses

    if kind == "apartment":
        scene = apartment
    elif kind == "corner colours":  # meshes with vertex colours take the corner-colour factor
        rng = np.random.default_rng(3)
        cc = rng.uniform(0.2, 1.0, (len(empty_room.triangles), 3, 3)).astype(np.float32)
        scene = dataclasses.replace(empty_room, corner_color=cc)
    else:
        from ans_debit.sim.scenes import load_scene

        scene = load_scene("tests/data/simple_room.glb")
    rc, rn = Renderer(scene, shading="compiled"), Renderer(scene, shading="numpy")
    views = _views(scene, 24, 1)
    for cam in (CameraConfig(), CameraConfig(hfov_deg=60, width_px=96, height_px=72)):
        for pose, pitch in views:
            a, b = rc.render(pose, cam, pitch), rn.render(pose, cam, pitch)
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth), (kind, pose, pitch)
        poses = [p for p, _ in views[:5]]
        for a, b in zip(rc.render_batch(poses, cam), rn.render_batch(poses, cam)):
            assert np.array_equal(a.rgb, b.rgb)
    assert rc.render(views[0][0]).rgb.std() > 5  # views with texture and light, not black frames


def test_shading_choice(monkeypatch, empty_room):
    from ans_debit.sim.render import default_shading

    monkeypatch.setenv("ANS_DEBIT_SHADING", "numpy")
    assert default_shading() == "numpy" and Renderer(empty_room).shading == "numpy"
    with pytest.raises(ValueError, match="shading 'gpu' is not one of compiled, numpy"):
        Renderer(empty_room, shading="gpu")
