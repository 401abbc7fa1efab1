import math

import numpy as np

from ans_debit.sim.render import Renderer
from mapping.frames import GridSpec, Pose2D
from mapping.global_map import GlobalMap, MapConfig
from mapping.projection import EgoMap, MapperConfig, depth_to_points, project_depth


def random_ego(rng, V=64, n=25):
    """Blocky random content (walls, furniture-sized boxes) rather than per-cell noise."""
    ob = np.zeros((V, V), np.float32)
    ex = np.zeros((V, V), np.float32)
    for _ in range(n):
        r, c = rng.integers(0, V, 2)
        h, w = rng.integers(2, 9, 2)
        ob[r : r + h, c : c + w] = 1.0
    r0 = rng.integers(0, V // 3)
    ex[r0:, :] = 1.0
    return EgoMap(ob * ex, np.maximum(ob, ex))


def test_max_aggregation_keeps_values_in_unit_interval():
    rng = np.random.default_rng(2)
    gm = GlobalMap.centred(MapConfig(size_m=12.0))
    for _ in range(5):
        gm.register(random_ego(rng), Pose2D(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3)))
        gm.mark_agent(Pose2D(0.0, 0.0, 0.0))
    assert gm.data.min() >= 0 and gm.data.max() <= 1
    assert gm.data[3].sum() == 1 and gm.data[2].sum() == 9


def test_projection_of_a_wall_ahead(empty_room):
    r = Renderer(empty_room)
    # facing the wall x = 0 from x = 2 (yaw +90 deg looks along -X): a wall row 2 m ahead
    f = r.render(Pose2D(2.0, 2.0, math.pi / 2))
    ego = project_depth(f.depth, 90.0, 1.25)
    V = 64
    rows = np.nonzero(ego.obstacle.any(1))[0]
    assert set(rows) <= {V - 1 - 40, V - 1 - 39}  # 2.0 m / 0.05 = 40 cells ahead (the boundary cell)
    assert ego.explored[V - 1 - 30, V // 2] == 1  # floor seen 1.5 m ahead
    assert ego.obstacle[V - 1 - 30, V // 2] == 0


def test_projection_with_pitch_sees_the_same_floor(empty_room):
    r = Renderer(empty_room)
    p = Pose2D(3.0, 3.5, 0.0)
    level = project_depth(r.render(p).depth, 90.0, 1.25)
    down = project_depth(r.render(p, pitch_deg=-30).depth, 90.0, 1.25, pitch_rad=math.radians(-30))
    both = (level.explored > 0) & (down.explored > 0)
    assert both.sum() > 300 and level.obstacle[both].sum() == down.obstacle[both].sum() == 0


def test_map_starts_at_its_size_and_grows_near_an_edge_keeping_its_content():
    cfg = MapConfig(size_m=6.0, grow_margin_m=1.0, grow_step_m=2.0, max_size_m=12.0)
    gm = GlobalMap.centred(cfg)
    assert gm.spec == GridSpec(-3.0, -3.0, 0.05, 120, 120)
    gm.data[0, 10, 100] = 1.0  # world (x, z) = (2.025, -2.475)
    assert gm.grow_to_hold(Pose2D(0.0, 0.0, 0.0), cfg) == (0, 0) and gm.spec.shape == (120, 120)
    # 0.5 m from the left edge (x = -3): 2 m (40 columns) more on the left only
    top, left = gm.grow_to_hold(Pose2D(-2.5, 0.0, 0.0), cfg)
    assert (top, left) == (0, 40) and gm.spec.shape == (120, 160) and gm.spec.origin_x == -5.0
    r, c = gm.spec.world_to_cell(2.025, -2.475)
    assert (r, c) == (10, 140) and gm.data[0, r, c] == 1.0 and gm.data.sum() == 1.0
    # near the bottom-right corner: both sides grow
    top, left = gm.grow_to_hold(Pose2D(2.6, 2.9, 0.0), cfg)
    assert (top, left) == (0, 0) and gm.spec.shape == (160, 200)
    # the cap: never beyond max_size_m a side
    for x in (-20.0, 20.0):
        gm.grow_to_hold(Pose2D(x, 0.0, 0.0), cfg)
    assert gm.spec.cols == 240 and gm.data.shape == (4, 160, 240)
    assert MapperConfig().vision_range_cells * MapperConfig().resolution_m == 3.2


def test_projection_edges_of_the_depth_and_height_ranges():
    """Readings of 0 or below are holes, a reading of exactly max_depth_m counts, and the height limits are
    strict: on a 5 x 5 image at pitch 0 the centre row's rays are level, so its points lie exactly at the
    camera height (0.88 m)."""
    cfg = MapperConfig(max_depth_m=2.0)
    for hole in (0.0, -1.0, -0.01):
        m = project_depth(np.full((5, 5), hole, np.float32), 90.0, 0.88, cfg)
        assert not m.explored.any() and not m.obstacle.any()
    assert project_depth(np.full((5, 5), 2.0, np.float32), 90.0, 0.88, cfg).explored.any()
    assert not project_depth(np.full((5, 5), 2.0001, np.float32), 90.0, 0.88, cfg).explored.any()
    depth = np.full((5, 5), 1.5, np.float32)
    depth[2] = 1.0  # the centre row's points nearer, in cells of their own
    below = depth.copy()
    below[:3] = 0.0  # only the two rows below the centre, whose points lie under the camera
    at_top = MapperConfig(obstacle_max_height_m=0.88)
    assert np.array_equal(project_depth(depth, 90.0, 0.88, at_top).explored, project_depth(below, 90.0, 0.88).explored)
    # a limit just above the camera takes the centre row in
    over = project_depth(depth, 90.0, 0.88, MapperConfig(obstacle_max_height_m=0.8801)).explored
    assert over.sum() > project_depth(below, 90.0, 0.88).explored.sum()
    # the obstacle band starts strictly above its lower limit: the centre row is not an obstacle at 0.88
    lo = project_depth(depth, 90.0, 0.88, MapperConfig(obstacle_min_height_m=0.88, obstacle_max_height_m=2.0))
    above = depth.copy()
    above[2:] = 0.0
    assert np.array_equal(
        lo.obstacle, project_depth(above, 90.0, 0.88, MapperConfig(obstacle_max_height_m=2.0)).obstacle
    )
    assert lo.obstacle.sum() < lo.explored.sum()


def test_depth_to_points_skips_holes_and_negative_readings():
    depth = np.array([[1.0, 0.0, -1.0], [2.0, -0.5, 3.0]], np.float32)
    fwd, right, up = depth_to_points(depth, 90.0, 0.88)
    assert sorted(fwd.round(6).tolist()) == [1.0, 2.0, 3.0] and len(right) == len(up) == 3


def _block_patches(V=64):
    """A: the floor ahead seen, with a 6 x 6 obstacle block in it; B: the same floor, seen free."""
    ex = np.zeros((V, V), np.float32)
    ex[20:, :] = 1.0
    ob = np.zeros((V, V), np.float32)
    ob[30:36, 29:35] = 1.0
    return EgoMap(ob, np.maximum(ex, ob)), EgoMap(np.zeros_like(ob), ex)


def test_logodds_fusion_clears_a_spurious_obstacle_that_max_keeps():
    a, b = _block_patches()
    pose = Pose2D(0.3, -0.2, 0.4)
    cfg = MapConfig(size_m=12.0, fusion="max")
    where = GlobalMap.centred(cfg)
    where.register(a, pose)
    block = where.obstacle > 0  # the block's map cells (max fusion, tested above)
    assert block.sum() >= 30

    gmax, glo = GlobalMap.centred(cfg), GlobalMap.centred(MapConfig(size_m=12.0, fusion="logodds"))
    for g in (gmax, glo):
        g.register(a, pose)
    assert (glo.obstacle == gmax.obstacle).all() and (glo.explored == gmax.explored).all()
    for k in range(1, 4):  # hit 1, miss 0.5: log-odds 0.5 after one free view, 0 (free) after two
        for g in (gmax, glo):
            g.register(b, pose)
        assert gmax.obstacle[block].all()
        if k < 2:
            assert glo.obstacle[block].all()
        else:
            assert not glo.obstacle[block].any()
        assert np.allclose(glo.logodds[block], 1.0 - 0.5 * k)
    assert (glo.explored == gmax.explored).all()  # explored merges by maximum either way
    assert glo.obstacle[~block].sum() == 0


def test_logodds_fusion_clips_and_leaves_unseen_cells_alone():
    a, b = _block_patches()
    pose = Pose2D(0.0, 0.0, 0.0)
    g = GlobalMap.centred(MapConfig(size_m=12.0, fusion="logodds", hit=1.0, miss=0.5, clip=4.0))
    for _ in range(10):
        g.register(a, pose)
    block = g.obstacle > 0
    assert np.allclose(g.logodds[block], 4.0)  # clipped at 4, not 10
    for _ in range(7):
        g.register(b, pose)
    assert g.obstacle[block].all()  # 4 - 3.5 = 0.5
    g.register(b, pose)
    assert not g.obstacle[block].any()
    # a patch that sees nothing (empty explored channel) changes nothing
    before = g.logodds.copy()
    g.register(EgoMap(np.zeros((64, 64), np.float32), np.zeros((64, 64), np.float32)), pose)
    assert (g.logodds == before).all()


def test_logodds_survive_map_growth_and_bad_fusion_is_refused():
    import pytest

    cfg = MapConfig(size_m=6.0, grow_margin_m=1.0, grow_step_m=2.0, max_size_m=12.0, fusion="logodds")
    a, b = _block_patches()
    g = GlobalMap.centred(cfg)
    g.register(a, Pose2D(0.0, 0.0, 0.0))
    n = int(g.obstacle.sum())
    top, left = g.grow_to_hold(Pose2D(-2.5, 0.0, 0.0), cfg)
    assert left == 40 and g.logodds.shape == g.spec.shape and int(g.obstacle.sum()) == n
    assert np.allclose(g.logodds[g.obstacle > 0], 1.0)
    g.register(b, Pose2D(0.0, 0.0, 0.0))
    g.register(b, Pose2D(0.0, 0.0, 0.0))
    assert g.obstacle.sum() == 0  # the same world cells, at their shifted indices, cleared
    with pytest.raises(ValueError, match="unknown map fusion 'mean'; choose one of max, logodds"):
        GlobalMap.centred(MapConfig(fusion="mean"))


def test_the_evaluators_true_map_merges_by_maximum_whatever_the_agents_fusion():
    from ans_debit.base.configtools import apply_override
    from ans_debit.runs.config import RunConfig
    from ans_debit.runs.evaluation import Tracker

    cfg = apply_override(RunConfig(), "agent.map.fusion=logodds")
    assert cfg.agent.map.fusion == "logodds"
    t = Tracker(cfg)
    assert t.shadow.config.fusion == "max" and t.shadow.logodds is None


# ------------------------------------------------------------------------------------------ bumps
def _ray_reference(gm, pose, bump, rows, cols):
    """A naive ray march from the camera to each cell's centre (1 mm steps): (surely behind, surely not) the
    bumped cell: the ray crosses the cell's inscribed disc before reaching a cell more than half a cell beyond,
    or it never comes within 0.75 of a cell of the bump's centre."""
    res = gm.spec.resolution_m
    bx = gm.spec.origin_x + (bump[1] + 0.5) * res
    bz = gm.spec.origin_z + (bump[0] + 0.5) * res
    b_range = math.hypot(bx - pose.x, bz - pose.z)
    sure, never = [], []
    for r, c in zip(rows, cols):
        tx = gm.spec.origin_x + (c + 0.5) * res
        tz = gm.spec.origin_z + (r + 0.5) * res
        n = max(2, int(math.hypot(tx - pose.x, tz - pose.z) / 0.001))
        closest = min(
            math.hypot(pose.x + (tx - pose.x) * k / n - bx, pose.z + (tz - pose.z) * k / n - bz) for k in range(n + 1)
        )
        far = math.hypot(tx - pose.x, tz - pose.z) > b_range + 0.5 * res
        sure.append(closest < 0.5 * res and far)
        never.append(closest > 0.75 * res or not far)
    return np.array(sure), np.array(never)


def test_cells_behind_a_bumped_cell_against_a_ray_march():
    gm = GlobalMap.centred(MapConfig(size_m=4.0))
    pose = Pose2D(0.013, -0.021, 0.4)
    bump = (30, 45)  # about 0.3 m ahead and to the side
    rr, cc = np.mgrid[20:50:1, 35:75:1]
    rows, cols = rr.ravel(), cc.ravel()
    got = gm.occluded(pose, rows, cols, only=bump)
    sure, never = _ray_reference(gm, pose, bump, rows, cols)
    assert sure.sum() >= 10 and never.sum() > 500
    assert got[sure].all() and not got[never].any()
    gm.bumped[bump] = True  # the same through the bumped layer
    assert np.array_equal(gm.occluded(pose, rows, cols), got)


def test_a_bump_stays_an_obstacle_and_nothing_is_seen_through_it():
    V = 64
    gm = GlobalMap.centred(MapConfig(size_m=12.0, bump_memory=True))
    pose = Pose2D(0.0, 0.0, 0.0)  # looking along -Z: up the rows
    free = EgoMap(np.zeros((V, V), np.float32), np.ones((V, V), np.float32))
    gm.register(free, pose)
    r0, c0 = gm.spec.world_to_cell(0.0, 0.0)
    ahead = lambda k: (r0 - k, c0)  # noqa: E731 - k cells straight ahead
    assert gm.explored[ahead(20)] == 1 and not gm.blocked.any()
    gm.mark_bump(ahead(3), pose, reach_m=3.6)  # what the floor "behind the wall" showed is forgotten
    assert gm.bumped[ahead(3)] and gm.blocked[ahead(3)] == 1
    assert gm.explored[ahead(20)] == 0 and gm.explored[ahead(2)] == 1 and gm.explored[r0 - 20, c0 + 30] == 1
    for _ in range(6):  # free views neither clear the bump nor reach past it
        gm.register(free, pose)
    assert gm.blocked[ahead(3)] == 1 and gm.explored[ahead(20)] == 0 and gm.explored[r0 - 20, c0 + 30] == 1
    off = GlobalMap.centred(MapConfig(size_m=12.0, bump_memory=False))
    off.mark_bump(ahead(3), pose, reach_m=3.6)
    assert not off.bumped.any()
    top, left = gm.grow_to_hold(Pose2D(0.0, -5.5, 0.0), MapConfig(size_m=12.0, bump_memory=True))
    assert top > 0 and gm.bumped[r0 - 3 + top, c0 + left]  # the layer follows the map's growth
