import math

import numpy as np
import pytest

from ans_debit.sim.render import Renderer
from mapping.frames import GridSpec, Pose2D, agent_to_frame
from mapping.global_map import GlobalMap, MapConfig, ego_cell_to_agent
from mapping.projection import EgoMap, MapperConfig, project_depth


def splat_reference(gm: GlobalMap, ego: EgoMap, pose: Pose2D):
    """Per-cell loop: every egocentric cell centre moved to the episode frame and written to its map cell."""
    out = np.zeros_like(gm.data[:2])
    V = ego.obstacle.shape[0]
    for r in range(V):
        for c in range(V):
            f, rt = ego_cell_to_agent(r, c, V, gm.spec.resolution_m)
            x, z = agent_to_frame(pose, f, rt)
            mr, mc = gm.spec.world_to_cell(float(x), float(z))
            for k, ch in enumerate((ego.obstacle, ego.explored)):
                out[k, mr, mc] = max(out[k, mr, mc], ch[r, c])
    return out


def pull_reference(gm: GlobalMap, ego: EgoMap, pose: Pose2D):
    """Per-cell loop the other way: each map cell centre, moved into the agent frame, reads the egocentric
    cell it falls in (explicit cos/sin)."""
    out = np.zeros_like(gm.data[:2])
    V, res = ego.obstacle.shape[0], gm.spec.resolution_m
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    for mr in range(gm.spec.rows):
        for mc in range(gm.spec.cols):
            x, z = gm.spec.cell_to_world(mr, mc)
            dx, dz = x - pose.x, z - pose.z
            if dx * dx + dz * dz > (2 * V * res) ** 2:
                continue
            fwd = -s * dx - c * dz
            right = c * dx - s * dz
            er, ec = V - 1 - math.floor(fwd / res), V // 2 + math.floor(right / res)
            if 0 <= er < V and 0 <= ec < V:
                out[0, mr, mc], out[1, mr, mc] = ego.obstacle[er, ec], ego.explored[er, ec]
    return out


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


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, math.pi, -math.pi / 2])
def test_registration_exact_for_axis_aligned_poses(yaw):
    rng = np.random.default_rng(0)
    gm = GlobalMap.centred(MapConfig(size_m=12.0))
    ego = random_ego(rng)
    pose = Pose2D(0.05 * 7, -0.05 * 11, yaw)  # on a cell corner
    gm.register(ego, pose)
    assert np.array_equal(gm.data[:2], splat_reference(gm, ego, pose))


@pytest.mark.parametrize("yaw", [0.3, 1.1, -2.5])
def test_registration_matches_reference_for_any_pose(yaw):
    rng = np.random.default_rng(1)
    gm = GlobalMap.centred(MapConfig(size_m=8.0))
    ego = random_ego(rng)
    pose = Pose2D(0.37, -1.21, yaw)
    gm.register(ego, pose)
    ref = pull_reference(gm, ego, pose)
    # identical but for cells whose centre falls within float rounding of an egocentric cell edge
    assert (gm.data[:2] != ref).mean() < 0.002
    assert gm.data[1].sum() > 0.9 * ego.explored.sum()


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
