"""The geometry the learned parts are trained on, against independent references: plain-Python per-sample
and per-cell loops, and rotation matrices written out by hand. Exact agreement is required where the
real mismatch is zero."""

import math

import numpy as np
import pytest

from ans_debit.sim.labels import VisibilityConfig, relative_pose, visibility
from ans_debit.sim.render import CameraConfig, Renderer
from mapping.frames import Pose2D, camera_to_world
from mapping.global_map import GlobalMap, MapConfig
from mapping.projection import EgoMap, MapperConfig, project_depth
from tests.conftest import box_room

# --------------------------------------------------------------------------------- visibility v*
# DEBiT's definition, written here rather than read from the code under test: 16 px patches, 4 x 4 samples,
# a patch is visible when half its samples are; occlusion tolerance 5 cm + 3% of the depth
DEFINITION = VisibilityConfig(patch_px=16, samples_per_side=4, patch_threshold=0.5, abs_tol_m=0.05, rel_tol=0.03)


def visibility_reference(goal_depth, goal_hfov, T_goal, cur_depth, cur_hfov, T_cur, cfg=DEFINITION):
    """v* one sample at a time: unproject with the goal depth, go to the world and into the current camera,
    project, test occlusion against the current depth. Returns (v, patches, fraction of samples visible)."""
    Hg, Wg = goal_depth.shape
    H, W = cur_depth.shape
    fg = (Wg / 2) / math.tan(math.radians(goal_hfov) / 2)
    f = (W / 2) / math.tan(math.radians(cur_hfov) / 2)
    Rg, tg = T_goal[:3, :3].tolist(), T_goal[:3, 3].tolist()
    Rc, tc = T_cur[:3, :3].tolist(), T_cur[:3, 3].tolist()
    p, s = cfg.patch_px, cfg.samples_per_side
    patches = []
    total = 0
    for pr in range(Hg // p):
        row = []
        for pc in range(Wg // p):
            seen = 0
            for i in range(s):
                for j in range(s):
                    u = pc * p + (j + 0.5) * (p / s)
                    v = pr * p + (i + 0.5) * (p / s)
                    z = float(goal_depth[int(v), int(u)])
                    if z <= 0:
                        continue
                    X = ((u - Wg / 2) / fg * z, (v - Hg / 2) / fg * z, z)
                    w = [sum(Rg[a][b] * X[b] for b in range(3)) + tg[a] for a in range(3)]
                    c = [sum(Rc[b][a] * (w[b] - tc[b]) for b in range(3)) for a in range(3)]
                    if c[2] <= 1e-3:
                        continue
                    uu, vv = c[0] / c[2] * f + W / 2, c[1] / c[2] * f + H / 2
                    if not (0 <= uu < W and 0 <= vv < H):
                        continue
                    d = float(cur_depth[int(vv), int(uu)])
                    if d > 0 and abs(c[2] - d) <= cfg.abs_tol_m + cfg.rel_tol * c[2]:
                        seen += 1
            row.append(1.0 if seen / (s * s) >= cfg.patch_threshold else 0.0)
            total += seen
        patches.append(row)
    patches = np.array(patches)
    return float(patches.mean()), patches, total / (patches.size * s * s)


@pytest.fixture(scope="module")
def furnished():
    scene = box_room(
        width=7.0,
        depth=5.0,
        obstacles=[
            ((2.0, 0.0, 1.8), (3.2, 1.1, 2.4)),
            ((4.5, 0.0, 3.0), (4.8, 2.7, 4.2)),
            ((1.0, 0.0, 4.0), (1.6, 0.4, 4.6)),
        ],
    )
    return Renderer(scene)


def _shot(r, x, z, yaw_deg, h=1.25, pitch_deg=0.0, hfov=90.0, w=112, hpx=112):
    cam = CameraConfig(width_px=w, height_px=hpx, hfov_deg=hfov, height_m=h)
    T = camera_to_world(x, z, math.radians(yaw_deg), h, math.radians(pitch_deg))
    return T, r.render_T(T, cam).depth, hfov


VIS_CASES = {
    "same-view": ((3.5, 4.5, 0), (3.5, 4.5, 0)),
    "step-back": ((3.5, 3.5, 0), (3.5, 4.6, 0)),
    "turned-40": ((3.5, 4.5, 0), (3.5, 4.5, 40)),  # the goal view leaves the image on one side
    "occluder-between": ((2.6, 1.2, 180), (2.6, 4.5, 180)),
    "facing-away": ((3.5, 4.5, 0), (3.5, 4.5, 180)),
    "side-by-side": ((2.0, 4.5, 10), (5.0, 4.0, 60)),
}


@pytest.mark.parametrize("name", list(VIS_CASES))
@pytest.mark.parametrize(
    "goal_cam,cur_cam",
    [
        (dict(), dict()),
        (dict(hfov=60.0, h=1.6, pitch_deg=-20.0), dict(hfov=90.0)),  # Instance-ImageNav: pitched, narrower goal
        (dict(hfov=110.0, h=0.8, pitch_deg=15.0, w=128, hpx=96), dict(hfov=75.0, w=64, hpx=48)),
    ],
    ids=["agent-cams", "pitched-goal", "sizes-and-fovs"],
)
def test_visibility_equals_the_per_sample_reference(furnished, name, goal_cam, cur_cam):
    (gx, gz, gyaw), (cx, cz, cyaw) = VIS_CASES[name]
    Tg, gd, gh = _shot(furnished, gx, gz, gyaw, **goal_cam)
    Tc, cd, ch = _shot(furnished, cx, cz, cyaw, **cur_cam)
    with np.errstate(all="raise"):  # no division by zero, no invalid value on the way
        got = visibility(gd, gh, Tg, cd, ch, Tc)
    v, patches, samples = visibility_reference(gd, gh, Tg, cd, ch, Tc)
    assert got.patches.shape == patches.shape == (gd.shape[0] // 16, gd.shape[1] // 16)
    assert np.array_equal(got.patches, patches) and got.v == v and got.samples == samples


def test_visibility_cases_are_not_trivial(furnished):
    """The reference cases above span the range (so the exact comparison says something)."""
    vs = {}
    for name, ((gx, gz, gyaw), (cx, cz, cyaw)) in VIS_CASES.items():
        Tg, gd, gh = _shot(furnished, gx, gz, gyaw)
        Tc, cd, ch = _shot(furnished, cx, cz, cyaw)
        vs[name] = visibility_reference(gd, gh, Tg, cd, ch, Tc)
    assert vs["same-view"][0] == 1.0 and vs["facing-away"][0] == 0.0
    assert 0.2 < vs["turned-40"][0] < 0.8
    cols = vs["turned-40"][1].mean(0)  # turned left: the goal view's left part stays in view, its right leaves
    assert cols[0] > 0.5 > cols[-1]
    assert vs["occluder-between"][0] < vs["step-back"][0]


def test_visibility_on_synthetic_depth_with_borders_and_holes():
    """A plane 3 m ahead with holes (no depth), the current camera shifted so part of the view leaves the
    image: random poses, compared exactly."""
    rng = np.random.default_rng(3)
    for _ in range(6):
        gd = np.full((96, 112), 3.0, np.float32) + rng.uniform(0, 0.3, (96, 112)).astype(np.float32)
        gd[rng.random((96, 112)) < 0.1] = 0.0
        cd = np.full((80, 80), 3.0, np.float32) + rng.uniform(0, 0.5, (80, 80)).astype(np.float32)
        Tg = camera_to_world(0.0, 0.0, 0.0, 1.25)
        Tc = camera_to_world(
            *rng.uniform(-0.8, 0.8, 2), rng.uniform(-0.5, 0.5), 1.25 + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)
        )
        got = visibility(gd, 90.0, Tg, cd, 70.0, Tc)
        v, patches, samples = visibility_reference(gd, 90.0, Tg, cd, 70.0, Tc)
        assert np.array_equal(got.patches, patches) and got.v == v and got.samples == samples


@pytest.mark.parametrize("shift_px,axis", [(1.5, 0), (-1.5, 0), (1.5, 1), (-1.5, 1)])
def test_samples_on_the_first_and_last_pixel_rows_and_columns(shift_px, axis):
    """Goal samples sit at 2, 6, ..., 110 px; shifting the current camera by 1.5 px puts a row or a column
    of them in the image's border pixels. Only those border pixels hold the right depth, so the border
    patches are visible exactly when the border pixels are read (threshold 1/4: one row of samples)."""
    cfg = VisibilityConfig(patch_threshold=0.25)
    f = 56.0  # 112 px at 90 deg
    gd = np.full((112, 112), 3.0, np.float32)
    cd = np.full((112, 112), 9.0, np.float32)
    border = 0 if shift_px > 0 else 111
    if axis == 0:
        cd[:, border] = 3.0
    else:
        cd[border, :] = 3.0
    Tg = camera_to_world(0.0, 0.0, 0.0, 1.25)
    Tc = Tg.copy()
    Tc[:3, 3] += Tg[:3, :3] @ (np.eye(3)[axis] * shift_px * 3.0 / f)  # along the camera's x (right) or y (down)
    got = visibility(gd, 90.0, Tg, cd, 90.0, Tc, cfg)
    v, patches, samples = visibility_reference(gd, 90.0, Tg, cd, 90.0, Tc, cfg)
    assert np.array_equal(got.patches, patches) and got.v == v and got.samples == samples
    line = patches[:, 0 if shift_px > 0 else -1] if axis == 0 else patches[0 if shift_px > 0 else -1]
    assert line.all() and v == pytest.approx(7 / 49)


@pytest.mark.parametrize("cfg", [VisibilityConfig(samples_per_side=3), VisibilityConfig(patch_px=14, rel_tol=0.0)])
def test_visibility_with_other_patch_layouts(furnished, cfg):
    Tg, gd, gh = _shot(furnished, 3.5, 3.5, 0)
    Tc, cd, ch = _shot(furnished, 3.3, 4.4, 15)
    got = visibility(gd, gh, Tg, cd, ch, Tc, cfg)
    v, patches, samples = visibility_reference(gd, gh, Tg, cd, ch, Tc, cfg)
    assert np.array_equal(got.patches, patches) and got.v == v and got.samples == samples and 0 < v < 1


def test_a_goal_image_smaller_than_a_patch_is_refused():
    T = camera_to_world(0.0, 0.0, 0.0, 1.25)
    for shape in ((8, 112), (112, 8)):
        with pytest.raises(ValueError, match="smaller than one 16px patch"):
            visibility(np.ones(shape, np.float32), 90.0, T, np.ones((112, 112), np.float32), 90.0, T)


def test_visibility_of_points_just_in_front_of_the_camera():
    """A goal plane 0.5 m away seen by a camera 0.45 m closer: the points are 5 cm in front of it."""
    gd = np.full((64, 64), 0.5, np.float32)
    cd = np.full((64, 64), 0.05, np.float32)
    Tg = camera_to_world(0.0, 0.0, 0.0, 1.25)
    Tc = camera_to_world(0.0, -0.45, 0.0, 1.25)
    got = visibility(gd, 90.0, Tg, cd, 170.0, Tc)  # a very wide current camera sees the whole plane
    v, patches, samples = visibility_reference(gd, 90.0, Tg, cd, 170.0, Tc)
    assert np.array_equal(got.patches, patches) and got.v == v and got.samples == samples
    assert v > 0.5


# ------------------------------------------------------------------------------------ relative pose
H1 = 1.25


def test_relative_pose_against_hand_written_matrices():
    cur = camera_to_world(0.0, 0.0, 0.0, H1)  # at the origin, looking along -Z
    # goal at world (2, 0.75 high, -3), turned 90 deg left: its axes in the world are x -> -Z, y -> -Y,
    # z (optical) -> -X
    goal = camera_to_world(2.0, -3.0, math.pi / 2, 0.75)
    R_w_goal = np.array([[0, 0, -1], [0, -1, 0], [-1, 0, 0]], float)
    assert np.allclose(goal[:3, :3], R_w_goal, atol=1e-12)
    t, R = relative_pose(cur, goal)
    # in the current camera (x right, y down, z forward): 2 m right, 0.5 m below, 3 m ahead
    assert np.allclose(t, [2.0, 0.5, 3.0])
    assert np.allclose(R, np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float), atol=1e-12)
    # a goal camera pitched 30 deg up at yaw 0: its optical axis is (0, sin 30, -cos 30) in the world,
    # which the current camera sees as (0, -0.5, 0.866)
    _, R = relative_pose(cur, camera_to_world(0.0, -1.0, 0.0, H1, math.radians(30)))
    assert np.allclose(R @ [0, 0, 1], [0.0, -0.5, math.sqrt(3) / 2])
    # by hand: R_cur^T R_goal = diag(1,-1,-1) rot_x(30) diag(1,-1,-1)
    assert np.allclose(R, [[1, 0, 0], [0, math.sqrt(3) / 2, -0.5], [0, 0.5, math.sqrt(3) / 2]])
    # the current camera turned 90 deg right (yaw -90, looking along +X): a goal at world (+4, h, 0) is
    # 4 m straight ahead, and a goal at world (0, h, +1) is 1 m to its right
    right = camera_to_world(0.0, 0.0, -math.pi / 2, H1)
    assert np.allclose(relative_pose(right, camera_to_world(4.0, 0.0, 0.0, H1)).t, [0, 0, 4])
    assert np.allclose(relative_pose(right, camera_to_world(0.0, 1.0, 0.0, H1)).t, [1, 0, 0])


def test_relative_pose_round_trips():
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = camera_to_world(*rng.uniform(-5, 5, 2), rng.uniform(-3, 3), rng.uniform(0.5, 1.8), rng.uniform(-1, 1))
        b = camera_to_world(*rng.uniform(-5, 5, 2), rng.uniform(-3, 3), rng.uniform(0.5, 1.8), rng.uniform(-1, 1))
        t_ab, R_ab = relative_pose(a, b)
        t_ba, R_ba = relative_pose(b, a)
        assert np.allclose(R_ab @ R_ba, np.eye(3)) and np.allclose(R_ab @ t_ba + t_ab, 0)
        T_ab = np.eye(4)
        T_ab[:3, :3], T_ab[:3, 3] = R_ab, t_ab
        assert np.allclose(a @ T_ab, b)  # composing gives the goal camera back
        assert np.isclose(np.linalg.det(R_ab), 1.0)


# ------------------------------------------------------------------------------- map registration
def register_reference(spec, data, ego: EgoMap, pose: Pose2D, res_ego: float) -> np.ndarray:
    """Per map cell: its centre in the agent frame (explicit cos/sin), the patch cell containing it, max."""
    out = data.copy()
    V = ego.obstacle.shape[0]
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    for r in range(spec.rows):
        z = spec.origin_z + (r + 0.5) * spec.resolution_m
        for col in range(spec.cols):
            x = spec.origin_x + (col + 0.5) * spec.resolution_m
            dx, dz = x - pose.x, z - pose.z
            fwd = -s * dx - c * dz  # forward is (-sin, -cos)
            right = c * dx - s * dz  # right is (cos, -sin)
            er = V - 1 - math.floor(fwd / res_ego)
            ec = V // 2 + math.floor(right / res_ego)
            if 0 <= er < V and 0 <= ec < V:
                out[0, r, col] = max(out[0, r, col], ego.obstacle[er, ec])
                out[1, r, col] = max(out[1, r, col], ego.explored[er, ec])
    return out


def graded_ego(rng, V):
    """Values other than 0 and 1, with blocks, so that shifts and mirrors change the result."""
    ob = np.zeros((V, V), np.float32)
    for _ in range(12):
        r, c = rng.integers(0, V, 2)
        ob[r : r + rng.integers(1, 6), c : c + rng.integers(1, 6)] = rng.uniform(0.1, 1.0)
    ob[V // 3 :, : V // 4] = np.maximum(ob[V // 3 :, : V // 4], 0.35)  # one side only
    ex = np.clip(ob + rng.uniform(0, 0.6, (V, V)).astype(np.float32) * (np.arange(V)[:, None] > V // 5), 0, 1)
    return EgoMap(ob, ex.astype(np.float32))


@pytest.mark.parametrize("yaw_deg", range(0, 360, 15))
def test_a_full_patch_reaches_its_far_corners(yaw_deg):
    """All-ones patches: every map cell whose centre is inside the 3.2 x 3.2 m patch, its far corners (3.6 m
    from the agent) included, must be set, at every heading."""
    gm = GlobalMap.centred(MapConfig(size_m=10.0, fusion="max"))
    ones = EgoMap(np.ones((64, 64), np.float32), np.ones((64, 64), np.float32))
    pose = Pose2D(0.013, -0.021, math.radians(yaw_deg))
    gm.register(ones, pose, 0.05)
    ref = register_reference(gm.spec, np.zeros_like(gm.data), ones, pose, 0.05)
    assert np.array_equal(gm.data, ref) and abs(gm.data[0].sum() - 64 * 64) < 64 * 4


def test_the_current_cell_block_and_visited_cells():
    gm = GlobalMap.centred(MapConfig(size_m=4.0, fusion="max"))
    for x, z in ((0.0, 0.0), (0.17, -0.33), (0.12, 0.12), (-1.97, 1.97)):
        gm.mark_agent(Pose2D(x, z, 0.0))
        r, c = gm.spec.world_to_cell(x, z)
        block = gm.data[2, max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2]
        assert block.all() and gm.data[2].sum() == block.size and gm.data[3, r, c] == 1.0
    assert gm.data[3].sum() == 4
    gm.mark_agent(Pose2D(50.0, 50.0, 0.0))  # outside the map: nothing to mark
    assert gm.data[2].sum() == 0 and gm.data[3].sum() == 4


def test_growth_on_each_side_at_the_exact_margin():
    cfg = MapConfig()  # 24 m, margin 4 m (80 cells), step 8 m (160 cells)
    for pose, side in (
        (Pose2D(0.0, -7.99, 0.0), "top"),
        (Pose2D(0.0, 7.96, 0.0), "bottom"),
        (Pose2D(-7.99, 0.0, 0.0), "left"),
        (Pose2D(7.96, 0.0, 0.0), "right"),
    ):
        gm = GlobalMap.centred(cfg)
        r, c = gm.spec.world_to_cell(pose.x, pose.z)
        near = {"top": r, "bottom": 479 - r, "left": c, "right": 479 - c}[side]
        assert near == 80  # exactly the margin: no growth yet
        assert gm.grow_to_hold(pose, cfg) == (0, 0) and gm.spec.shape == (480, 480)
        step = Pose2D(
            pose.x + {"left": -0.05, "right": 0.05}.get(side, 0.0),
            pose.z + {"top": -0.05, "bottom": 0.05}.get(side, 0.0),
            0.0,
        )
        top, left = gm.grow_to_hold(step, cfg)
        grown = {
            "top": (160, 0, 640, 480),
            "bottom": (0, 0, 640, 480),
            "left": (0, 160, 480, 640),
            "right": (0, 0, 480, 640),
        }[side]
        assert (top, left, gm.spec.rows, gm.spec.cols) == grown, side
        assert gm.spec.origin_z == -12.0 - top * 0.05 and gm.spec.origin_x == -12.0 - left * 0.05
    assert GlobalMap.centred(MapConfig(size_m=9.0, fusion="max")).spec.origin_x == -4.5  # centred on the start


def test_registration_defaults():
    gm = GlobalMap.centred(MapConfig(fusion="max"))
    assert gm.spec.origin_x == gm.spec.origin_z == -12.0 and gm.spec.shape == (480, 480)
    ego = EgoMap(np.ones((64, 64), np.float32), np.ones((64, 64), np.float32))
    gm.register(ego, Pose2D(0.0, 0.0, 0.0))  # res_ego defaults to the map's 5 cm
    assert gm.data[0].sum() == 64 * 64 and gm.data[0, 240 - 64 : 240, 240 - 32 : 240 + 32].all()
    # growth with the default margins: 4 m from an edge grows 8 m on that side, never past 200 m
    assert gm.grow_to_hold(Pose2D(7.9, 0.0, 0.0), MapConfig()) == (0, 0) and gm.spec.cols == 480  # 81 cells
    assert gm.grow_to_hold(Pose2D(8.0, 0.0, 0.0), MapConfig()) == (0, 0) and gm.spec.cols == 640  # 79 cells
    for k in range(40):
        gm.grow_to_hold(Pose2D(-20.0 - 10 * k, 0.0, 0.0), MapConfig())
    assert gm.spec.cols == 4000


@pytest.mark.parametrize(
    "map_res,ego_res,V",
    [(0.05, 0.05, 64), (0.1, 0.05, 64), (0.05, 0.025, 48), (0.025, 0.05, 33)],
)
def test_registration_equals_the_per_cell_reference(map_res, ego_res, V):
    rng = np.random.default_rng(int(map_res * 1000 + V))
    gm = GlobalMap.centred(MapConfig(resolution_m=map_res, size_m=9.0, fusion="max"))
    ref = gm.data.copy()
    for _ in range(3):  # several patches: max aggregation
        pose = Pose2D(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi))
        ego = graded_ego(rng, V)
        ref = register_reference(gm.spec, ref, ego, pose, ego_res)
        with np.errstate(all="raise"):
            gm.register(ego, pose, ego_res)
    assert np.array_equal(gm.data, ref)
    assert len(np.unique(gm.data[0])) > 5  # the graded values survived


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, math.pi, -math.pi / 2])
def test_registration_of_an_asymmetric_patch_at_axis_aligned_poses(yaw):
    """Hand check: a single marked cell 1 m ahead and 0.5 m to the right lands where it must."""
    V = 64
    ob = np.zeros((V, V), np.float32)
    ob[V - 1 - 20, V // 2 + 10] = 0.7  # 20 cells (1.0-1.05 m) ahead, 10 cells (0.5-0.55 m) right
    gm = GlobalMap.centred(MapConfig(size_m=8.0, fusion="max"))
    pose = Pose2D(0.0, 0.0, yaw)
    gm.register(EgoMap(ob, ob), pose, 0.05)
    fwd = (-math.sin(yaw), -math.cos(yaw))
    right = (math.cos(yaw), -math.sin(yaw))
    x = 1.025 * fwd[0] + 0.525 * right[0]
    z = 1.025 * fwd[1] + 0.525 * right[1]
    r, c = gm.spec.world_to_cell(x, z)
    assert gm.data[0, r, c] == np.float32(0.7) and np.count_nonzero(gm.data[0]) == 1


# ------------------------------------------------------------------------------------ projection
# the projection's definition, written here: 5 cm cells, 64 of them (3.2 m), obstacles 0.10-1.50 m above the
# floor, depth beyond 10 m ignored
PROJECTION = MapperConfig(
    resolution_m=0.05, vision_range_cells=64, obstacle_min_height_m=0.10, obstacle_max_height_m=1.50, max_depth_m=10.0
)


def projection_reference(depth, hfov, height, cfg: MapperConfig, pitch):
    V, res = cfg.vision_range_cells, cfg.resolution_m
    H, W = depth.shape
    f = (W / 2) / math.tan(math.radians(hfov) / 2)
    ob = np.zeros((V, V), np.float32)
    ex = np.zeros((V, V), np.float32)
    cp, sp = math.cos(pitch), math.sin(pitch)
    for v in range(H):
        for u in range(W):
            z = float(depth[v, u])
            if not (0 < z <= cfg.max_depth_m):
                continue
            right, down = (u + 0.5 - W / 2) / f * z, (v + 0.5 - H / 2) / f * z
            # camera pitched up by `pitch` about its x axis: forward and up in the agent's frame
            forward = z * cp + down * sp
            up = z * sp - down * cp
            h = height + up
            row, col = V - 1 - math.floor(forward / res), V // 2 + math.floor(right / res)
            if forward < 0 or not (0 <= row < V and 0 <= col < V) or h >= cfg.obstacle_max_height_m:
                continue
            ex[row, col] = 1.0
            if h > cfg.obstacle_min_height_m:
                ob[row, col] = 1.0
    return ob, ex


@pytest.mark.parametrize(
    "hfov,size,height,pitch_deg,cfg",
    [
        (90, (112, 112), 1.25, 0, None),  # the default configuration, against the definition above
        (60, (96, 128), 0.9, -30, MapperConfig(obstacle_min_height_m=0.3, max_depth_m=4.0)),
        (110, (64, 64), 1.5, 20, MapperConfig(resolution_m=0.1, vision_range_cells=40, obstacle_max_height_m=1.2)),
    ],
)
def test_projection_equals_the_per_pixel_reference(furnished, hfov, size, height, pitch_deg, cfg):
    cam = CameraConfig(width_px=size[1], height_px=size[0], hfov_deg=hfov, height_m=height, pitch_deg=pitch_deg)
    for x, z, yaw in ((3.5, 4.5, 0.0), (1.0, 1.0, -2.4), (5.5, 2.5, 1.9)):
        depth = furnished.render(Pose2D(x, z, yaw), cam, pitch_deg=pitch_deg).depth
        depth[::7, ::5] *= 1.7  # some readings beyond the patch and beyond max_depth_m
        if cfg is None:
            got = project_depth(depth, hfov, height, pitch_rad=math.radians(pitch_deg))
        else:
            got = project_depth(depth, hfov, height, cfg, math.radians(pitch_deg))
        ob, ex = projection_reference(depth, hfov, height, cfg or PROJECTION, math.radians(pitch_deg))
        assert np.array_equal(got.obstacle, ob) and np.array_equal(got.explored, ex)
        assert ex.sum() > 50


def test_projection_is_not_mirrored():
    """A synthetic wall only on the right half of the image lands right of the agent."""
    depth = np.zeros((112, 112), np.float32)
    depth[30:70, 80:] = 2.0  # right part of the image, at camera height: an obstacle 2 m ahead
    got = project_depth(depth, 90.0, 1.25)
    rows, cols = np.nonzero(got.obstacle)
    assert len(cols) and cols.min() > 64 // 2 and set(rows) == {64 - 1 - 40}


def test_projection_depth_range_and_defaults_on_synthetic_depth():
    """Readings beyond max_depth_m are dropped even when they would land in the patch (a camera looking
    steeply down at a fictitious 9.5 / 10.5 m), with the default config and with a shorter range."""
    pitch = math.radians(-75.0)
    near = np.full((32, 32), 9.5, np.float32)
    assert project_depth(near, 90.0, 1.25, pitch_rad=pitch).explored.sum() > 0  # inside the default 10 m
    assert project_depth(near * (10.5 / 9.5), 90.0, 1.25, pitch_rad=pitch).explored.sum() == 0
    flat = np.full((32, 32), 2.0, np.float32)
    assert project_depth(flat, 90.0, 1.25, MapperConfig(max_depth_m=1.5)).explored.sum() == 0
    assert project_depth(flat, 90.0, 1.25, MapperConfig(max_depth_m=2.5)).explored.sum() > 0
    from mapping.projection import depth_to_points

    d = np.random.default_rng(0).uniform(0.5, 3.0, (9, 7)).astype(np.float32)  # odd sizes
    a = depth_to_points(d, 90.0, 1.25)
    b = depth_to_points(d, 90.0, 1.25, 0.0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    ob, ex = projection_reference(d, 90.0, 1.25, PROJECTION, 0.0)
    got = project_depth(d, 90.0, 1.25)
    assert np.array_equal(got.explored, ex) and np.array_equal(got.obstacle, ob) and ex.sum() > 0
    assert hash(MapperConfig()) == hash(MapperConfig())


@pytest.mark.parametrize(
    "pose",
    [
        Pose2D(-4.0, -4.0, math.pi / 4),  # near the top-left corner, facing it (-X and -Z)
        Pose2D(4.0, 4.0, -3 * math.pi / 4),  # the bottom-right one
        Pose2D(-4.2, 3.9, 3 * math.pi / 4),  # bottom-left
        Pose2D(4.3, -4.1, -math.pi / 4),  # top-right
    ],
)
def test_registration_over_the_map_edges_equals_the_per_cell_reference(pose):
    """A patch that runs over two edges of the map fills their outermost rows and columns, no more."""
    rng = np.random.default_rng(7)
    gm = GlobalMap.centred(MapConfig(size_m=9.0, fusion="max"))
    ego = graded_ego(rng, 64)
    ref = register_reference(gm.spec, gm.data.copy(), ego, pose, 0.05)
    gm.register(ego, pose, 0.05)
    assert np.array_equal(gm.data, ref)
    seen = gm.data[1] > 0
    r, c = gm.spec.world_to_cell(pose.x, pose.z)
    assert seen[0 if r < 90 else -1].any() and seen[:, 0 if c < 90 else -1].any()


def test_capped_growth_shares_the_room_left_by_the_ratio_of_the_paddings():
    from mapping.global_map import _fit

    assert _fit(10, 20, 100, 4000) == (10, 20)  # room enough: unchanged
    assert _fit(160, 160, 3900, 4000) == (50, 50)
    assert _fit(160, 160, 3800, 4000) == (100, 100)  # room for either padding alone, not for both
    assert _fit(100, 300, 3900, 4000) == (25, 75)
    assert _fit(160, 0, 3950, 4000) == (50, 0) and _fit(0, 160, 3950, 4000) == (0, 50)
    assert _fit(5, 5, 4100, 4000) == (0, 0)  # already past the cap: no room


def test_growth_in_steps_of_one_cell_adds_exactly_what_the_margin_needs():
    cfg = MapConfig(size_m=4.0, grow_margin_m=0.5, grow_step_m=0.05)  # 80 cells, margin 10, step 1 cell
    gm = GlobalMap.centred(cfg)
    r, c = gm.spec.world_to_cell(0.0, -1.63)  # 7 rows from the top edge: 3 rows short of the margin
    assert r == 7
    assert gm.grow_to_hold(Pose2D(0.0, -1.63, 0.0), cfg) == (3, 0) and gm.spec.shape == (83, 80)


def test_the_current_cell_block_at_the_top_and_left_edges():
    gm = GlobalMap.centred(MapConfig(size_m=4.0, fusion="max"))
    gm.mark_agent(Pose2D(-1.98, -1.98, 0.0))  # cell (0, 0)
    assert gm.data[2, 0:2, 0:2].all() and gm.data[2].sum() == 4 and gm.data[3, 0, 0] == 1.0


@pytest.mark.parametrize("map_res,ego_res,V", [(0.05, 0.025, 48), (0.1, 0.05, 64), (0.025, 0.05, 33)])
def test_registration_reaches_the_far_corners_of_the_patch(map_res, ego_res, V):
    """A full patch turned so that one far corner points along a map axis, where the window must reach
    sqrt(1.25) V' cells (V' = V ego_res / map_res) from the agent."""
    corner = math.atan2(0.5, 1.0)
    for yaw in (corner, -corner, math.pi / 2 + corner, math.pi - corner, -math.pi / 2 - corner):
        gm = GlobalMap.centred(MapConfig(resolution_m=map_res, size_m=12.0, fusion="max"))
        ego = EgoMap(np.ones((V, V), np.float32), np.ones((V, V), np.float32))
        pose = Pose2D(0.013, -0.021, yaw)
        ref = register_reference(gm.spec, gm.data.copy(), ego, pose, ego_res)
        gm.register(ego, pose, ego_res)
        assert np.array_equal(gm.data, ref), yaw


def test_the_obstacle_and_explored_channels_are_views_of_the_map_data():
    gm = GlobalMap.centred(MapConfig(size_m=2.0, fusion="max"))
    gm.data[0, 3, 4] = 1.0
    gm.data[1, 5, 6] = 0.5
    assert gm.obstacle.shape == gm.explored.shape == gm.spec.shape
    assert gm.obstacle[3, 4] == 1.0 and gm.explored[5, 6] == 0.5 and gm.obstacle.sum() == 1.0
    assert np.shares_memory(gm.obstacle, gm.data) and np.shares_memory(gm.explored, gm.data)


@pytest.mark.parametrize(
    "goal_shape,cur_shape,shift",
    [
        ((49, 65), (47, 63), (0.0, 0.0)),  # odd sizes: the image centre is at a half pixel
        ((49, 65), (47, 63), (0.021, -0.013)),
        ((48, 64), (48, 64), (0.09, 0.0)),  # the left column of samples lands within a pixel left of the image
        ((48, 64), (48, 64), (0.0, 0.09)),  # the top row within a pixel above it
    ],
)
def test_visibility_per_sample_at_odd_sizes_and_just_outside_the_image(goal_shape, cur_shape, shift):
    """The sample fraction (not only the thresholded patches) against the reference, on a plane 2 m
    ahead with holes and negative (invalid) goal readings."""
    rng = np.random.default_rng(11)
    cfg = VisibilityConfig(patch_px=7, samples_per_side=4)
    gd = np.full(goal_shape, 2.0, np.float32) + rng.uniform(0, 0.02, goal_shape).astype(np.float32)
    gd[rng.random(goal_shape) < 0.1] = 0.0
    gd[rng.random(goal_shape) < 0.1] = -1.0
    cd = np.full(cur_shape, 2.0, np.float32) + rng.uniform(0, 0.02, cur_shape).astype(np.float32)
    cd[:, 1::2] = 9.0  # stripes one pixel wide: a half-pixel error in the projection reads the wrong column
    cd[1::2, ::4] = 9.0
    Tg = camera_to_world(0.0, 0.0, 0.0, 1.25)
    Tc = Tg.copy()
    Tc[:3, 3] += Tg[:3, :3] @ np.array([shift[0], shift[1], 0.0])  # right and down in the camera
    got = visibility(gd, 90.0, Tg, cd, 90.0, Tc, cfg)
    v, patches, samples = visibility_reference(gd, 90.0, Tg, cd, 90.0, Tc, cfg)
    assert np.array_equal(got.patches, patches) and got.v == v and got.samples == samples
    assert 0.15 < samples < 0.95


def test_growth_towards_the_bottom_and_right_from_any_cell():
    # rows - 1 - r for the distance to the bottom edge: row 420 (a bit pattern unlike 479's) is 59 cells
    # from it, inside the 80-cell margin
    for pose, grown in ((Pose2D(0.0, 9.03, 0.0), (640, 480)), (Pose2D(9.03, 0.0, 0.0), (480, 640))):
        gm = GlobalMap.centred(MapConfig(fusion="max"))
        r, c = gm.spec.world_to_cell(pose.x, pose.z)
        assert 420 in (r, c)
        assert gm.grow_to_hold(pose, MapConfig()) == (0, 0) and gm.spec.shape == grown


def test_map_config_is_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        MapConfig().size_m = 1.0
