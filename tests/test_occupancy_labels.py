"""The true-occupancy labels of the learned mapper (``ans_debit.sim.occupancy_labels``) against geometry worked
out by hand: a floor with one wall across the view, its depth image traced analytically (ray against plane),
the cells the camera sees derived from the angles."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ans_debit.sim.occupancy_labels import occupancy_label
from mapping.frames import GridSpec, camera_to_world
from mapping.projection import MapperConfig

RES, V, H_CAM = 0.05, 64, 1.25
WALL_F = (1.95, 2.05)  # the wall's extent ahead of the camera (its face at 1.95 m; also moved to 2.75 m) ...
WALL_R = (-0.2, 0.6)  # ... and across (to the right); not symmetric, so a mirrored patch fails
WALL_TOP = 2.0
X0, Z0, YAW = 1.3, -0.7, 0.7  # the camera's place and heading in the world


def _agent_frame(x, z):
    """(forward, right) of world points from the camera: forward (-sin a, -cos a), right (cos a, -sin a)."""
    dx, dz = x - X0, z - Z0
    return -math.sin(YAW) * dx - math.cos(YAW) * dz, math.cos(YAW) * dx - math.sin(YAW) * dz


def _scene(wf=WALL_F):
    spec = GridSpec(-6.0, -6.0, RES, 240, 240)
    rows, cols = np.mgrid[0 : spec.rows, 0 : spec.cols]
    x, z = spec.cell_to_world(rows, cols)
    f, r = _agent_frame(x, z)
    wall = (f >= wf[0]) & (f < wf[1]) & (r >= WALL_R[0]) & (r < WALL_R[1])
    floor = np.ones(spec.shape, bool)
    return SimpleNamespace(spec=spec, obstacle=wall, free=floor & ~wall, floor_y=0.0)


def _depth(wf=WALL_F, W=112, hfov=90.0):
    """Depth (along the optical axis) of each pixel of a level camera H_CAM above the floor facing the wall."""
    fpx = (W / 2) / math.tan(math.radians(hfov) / 2)
    a = (np.arange(W) + 0.5 - W / 2) / fpx  # right per unit depth
    b = (np.arange(W) + 0.5 - W / 2) / fpx  # down per unit depth
    A, B = np.meshgrid(a, b)
    with np.errstate(divide="ignore"):
        floor = np.where(B > 0, H_CAM / B, np.inf)
    zc = wf[0]
    hits_wall = (A * zc >= WALL_R[0]) & (A * zc < WALL_R[1]) & (H_CAM - B * zc >= 0) & (H_CAM - B * zc <= WALL_TOP)
    d = np.minimum(floor, np.where(hits_wall, zc, np.inf))
    return np.where(np.isfinite(d), d, 0.0).astype(np.float32)


def _cells():
    rows, cols = np.mgrid[0:V, 0:V]
    return (V - 1 - rows + 0.5) * RES, (cols - V // 2 + 0.5) * RES


def _expected(wf=WALL_F):
    """(obstacle, explored, ambiguous) of the patch, from the angles: the 90 deg square camera sees the floor
    at (f, r) if |r| < f (the horizontal field) and f > H_CAM (the vertical one: 45 deg down), unless the
    wall hides it (beyond the face, and the line of sight crosses the face within the wall)."""
    f, r = _cells()
    wall = (f > wf[0]) & (f < wf[1]) & (r > WALL_R[0]) & (r < WALL_R[1])
    cross = r * wf[0] / f  # where the line of sight to (f, r) crosses the face's plane
    hidden = (f > wf[0]) & (cross > WALL_R[0]) & (cross < WALL_R[1])
    floor_seen = (np.abs(r) < f) & (f > H_CAM) & ~hidden & ~wall
    amb = (
        (np.abs(np.abs(r) - f) < 1.5 * RES)
        | (np.abs(f - H_CAM) < 1.5 * RES)
        | ((f > wf[0] - 2 * RES) & (f < wf[1] + 3 * RES))
        | (np.minimum(np.abs(cross - WALL_R[0]), np.abs(cross - WALL_R[1])) < 2 * RES)
        | (np.minimum(np.abs(r - WALL_R[0]), np.abs(r - WALL_R[1])) < 2 * RES)
    )
    return wall, floor_seen | wall, amb


def _T():
    return camera_to_world(X0, Z0, YAW, H_CAM)


@pytest.mark.parametrize("face_m", [1.95, 2.75])
def test_visible_label_matches_the_geometry(face_m):
    wf = (face_m, face_m + 0.1)
    lab = occupancy_label(_scene(wf), _depth(wf), _T(), 90.0, "visible")
    wall, seen, amb = _expected(wf)
    ok = ~amb
    assert ok.sum() > 1000
    np.testing.assert_array_equal(lab.explored[ok] > 0, seen[ok])
    np.testing.assert_array_equal(lab.obstacle[ok] > 0, wall[ok])
    # the wall is labelled without holes: every column across it has obstacle cells (the ego cells sample the
    # rotated world grid at their centres, so its jagged edge may drop a cell of the first row here and there)
    f, r = _cells()
    core = (r > WALL_R[0] + 2 * RES) & (r < WALL_R[1] - 2 * RES)
    band = core & (f > wf[0]) & (f < wf[1])
    assert band.any() and (lab.obstacle[band] > 0).mean() > 0.8
    cols = np.unique(np.nonzero(band)[1])
    assert len(cols) >= 10 and all((lab.obstacle[:, c][band[:, c]] > 0).any() for c in cols)
    behind = core & (f > wf[1] + RES) & (f < wf[1] + 0.3)  # past the rotated raster's jagged back edge
    assert behind.any() and not (lab.explored[behind] > 0).any()


def test_anticipated_label_holds_what_the_wall_hides():
    lab = occupancy_label(_scene(), _depth(), _T(), 90.0, "anticipated")
    wall, _, amb = _expected()
    f, r = _cells()
    wedge = np.abs(r) < f
    ok = ~amb
    np.testing.assert_array_equal(lab.explored[ok] > 0, wedge[ok])
    np.testing.assert_array_equal(lab.obstacle[ok] > 0, wall[ok])
    vis = occupancy_label(_scene(), _depth(), _T(), 90.0, "visible")
    assert not ((vis.explored > 0) & ~(lab.explored > 0)).any()  # what is seen is anticipated too


def test_the_label_ignores_what_lies_outside_the_grid_and_refuses_bad_modes():
    g = _scene()
    g.free[:] = False  # no floor known anywhere: nothing to label but the wall
    lab = occupancy_label(g, _depth(), _T(), 90.0)
    assert (lab.explored == lab.obstacle).all() and lab.obstacle.sum() > 20
    with pytest.raises(ValueError, match="visible or anticipated"):
        occupancy_label(g, _depth(), _T(), 90.0, "seen")


def test_the_labels_agree_with_the_depth_projection_on_a_rendered_apartment():
    """On rendered views of a procedural apartment, nearly every cell the depth projection marks explored is
    seen in the visible label, and the two mostly agree on which are free."""
    from ans_debit.sim.scenes import load_scene, split_scene_ids
    from ans_debit.training.pairs import PoolConfig, render_pool
    from mapping.projection import project_depth

    scene = load_scene(split_scene_ids("val")[0])
    pool = render_pool(scene, PoolConfig(goals=2), 3)
    cam = PoolConfig().camera
    inter = union = dep_n = dep_in = 0
    for d, T, h in zip(pool.depth, pool.T, pool.hfov):
        vis = occupancy_label(scene.navgrid, d, T, float(h))
        dep = project_depth(d, float(h), cam.height_m, MapperConfig())
        a, b = dep.explored > 0, vis.explored > 0
        dep_n += a.sum()
        dep_in += (a & b).sum()
        fa, fb = a & (dep.obstacle == 0), b & (vis.obstacle == 0)
        inter += (fa & fb).sum()
        union += (fa | fb).sum()
    assert dep_in / dep_n > 0.95
    assert inter / union > 0.6
