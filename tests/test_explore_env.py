"""The map-level exploration environment (ans_debit.sim.explore_env): its sensor footprint against an
independent ray march, the gymnasium contract, seeding, the reward's bookkeeping, and the same goals replayed
in the full simulator."""

import math

import numpy as np
import pytest

from ans_debit.sim.explore_env import ExploreEnvConfig, Footprint, MapExploreEnv, goal_cell, pooled_window
from mapping.frames import GridSpec, Pose2D

SCENE = "procedural:v1/10000"  # the suite's apartment (tests/conftest.py), loaded once per process


def naive_footprint(obstacle, floor, spec, pose, V=64, hfov_deg=90.0, near_m=1.25):
    """Per patch cell: in the field of view, and no obstacle cell crossed on the straight line from the agent
    to it (sampled every 1/8 cell, the cell itself excluded); explored = visible obstacle, or visible floor
    at least near_m ahead. Independent of Footprint's ray bins."""
    res = spec.resolution_m
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    er, ec = np.mgrid[0:V, 0:V]
    f, r = (V - 1 - er + 0.5) * res, (ec - V // 2 + 0.5) * res
    d = np.hypot(f, r)

    def at(mask, f, r):
        rr, cc = spec.world_to_cell(pose.x - s * f + c * r, pose.z - c * f - s * r)
        ok = spec.in_bounds(rr, cc)
        return ok & mask[np.clip(rr, 0, spec.rows - 1), np.clip(cc, 0, spec.cols - 1)]

    blocked = np.zeros((V, V), bool)
    for t in np.arange(0.0, d.max(), res / 8):
        on = t < d - res  # samples short of the cell itself
        frac = np.where(on, t / d, 0.0)
        blocked |= on & at(obstacle, f * frac, r * frac)
    vis = (np.abs(np.arctan2(r, f)) <= math.radians(hfov_deg) / 2) & ~blocked
    obst = vis & at(obstacle, f, r)
    return obst, obst | (vis & at(floor, f, r) & (f >= near_m))


def test_footprint_matches_a_naive_ray_march_behind_a_wall_and_a_pillar():
    spec = GridSpec(-5.0, -5.0, 0.05, 200, 200)
    obstacle = np.zeros(spec.shape, bool)
    r, c = spec.world_to_cell(0.0, -2.0)  # a wall 2 m ahead of an agent at the origin facing -Z, 1 m wide
    obstacle[r, c - 20 : c + 1] = True
    pr, pc = spec.world_to_cell(0.9, -1.0)  # and a pillar to the right
    obstacle[pr - 2 : pr + 2, pc - 2 : pc + 2] = True
    floor = ~obstacle
    pose = Pose2D(0.0, 0.0, 0.3)
    ego = Footprint(ExploreEnvConfig())(obstacle, floor, spec, pose)
    n_obst, n_expl = naive_footprint(obstacle, floor, spec, pose)
    got = ego.explored > 0.5
    assert got.sum() > 500 and n_expl.sum() > 500
    # the two disagree only along shadow edges: a few percent of the cells at most
    assert (got ^ n_expl).sum() <= 0.03 * n_expl.sum(), ((got ^ n_expl).sum(), n_expl.sum())
    assert n_obst.sum() >= 15 and ((ego.obstacle > 0.5) ^ n_obst).sum() <= 0.2 * n_obst.sum()
    # nothing right behind the wall's middle is seen, no floor nearer than 1.25 m either
    V = 64
    assert not got[: V - 1 - int(2.3 / 0.05), V // 2 - 3 : V // 2].any()
    near = np.zeros((V, V), bool)
    near[V - int(1.2 / 0.05) :, :] = True
    assert not (got & near & (ego.obstacle < 0.5)).any()


def test_pooled_window_is_a_max_pool_centred_on_the_agent_and_zero_outside():
    data = np.zeros((4, 40, 40), np.float32)
    data[0, 10, 12] = 1.0
    w = pooled_window(data, (10, 10), cells=8, factor=2)  # 16 map cells: rows 2..17, cols 2..17
    assert w.shape == (4, 8, 8)
    assert w[0, (10 - 2) // 2, (12 - 2) // 2] == 1.0 and w.sum() == 1.0
    edge = pooled_window(np.ones((4, 40, 40), np.float32), (0, 0), cells=8, factor=2)
    assert edge[:, :4, :].max() == 0.0 and edge[:, 4:, 4:].min() == 1.0


def test_goal_cell_maps_the_action_square_onto_the_goal_range_and_clips():
    spec = GridSpec(0.0, 0.0, 0.05, 1000, 1000)
    assert goal_cell([0.5, -0.25], (500, 500), spec, 10.0) == (600, 450)
    assert goal_cell([3.0, -3.0], (500, 500), spec, 10.0) == (700, 300)  # clipped to [-1, 1]
    assert goal_cell([1.0, 1.0], (990, 10), spec, 10.0) == (999, 210)  # kept inside the map


def test_the_environment_passes_gymnasiums_checker_and_is_registered():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = MapExploreEnv(ExploreEnvConfig(scenes=(SCENE,), max_steps=50))
    check_env(env, skip_render_check=True)
    made = gym.make("ans_debit/MapExplore-v0", scenes=(SCENE,), max_steps=50)
    obs, _ = made.reset(seed=0)
    assert obs["map"].shape == (8, 64, 64) and obs["heading"].shape == (2,)


def _episode(seed, actions):
    env = MapExploreEnv(ExploreEnvConfig(scenes=(SCENE,), max_steps=25 * len(actions)))
    obs, info = env.reset(seed=seed)
    first = info["explored_m2"]
    rewards, poses = [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(np.asarray(a, np.float32))
        rewards.append(r)
        poses.append((env.driver.pose.x, env.driver.pose.z, env.driver.belief.x))
    return env, obs, first, rewards, poses, info, trunc


def test_same_seed_same_episode_and_the_reward_is_the_newly_explored_area():
    acts = [(0.3, 0.2), (-0.4, 0.1), (0.0, -0.5), (0.2, 0.2)]
    env, obs, first, rewards, poses, info, trunc = _episode(3, acts)
    _, obs2, _, rewards2, poses2, _, _ = _episode(3, acts)
    _, _, _, _, poses3, _, _ = _episode(4, acts)
    assert poses == poses2 and rewards == rewards2 and np.array_equal(obs["map"], obs2["map"])
    assert poses != poses3
    assert trunc and info["steps"] == 100
    scale = env.config.reward_scale
    assert sum(rewards) == pytest.approx((info["explored_m2"] - first) * scale, rel=1e-9)
    assert all(r >= 0 for r in rewards) and sum(rewards) > 0
    # the odometry belief drifts from the truth (LoCoBot noise), the map is the belief's
    assert poses[-1][0] != poses[-1][2]
    assert 0.0 < info["coverage"] <= 1.0
    # the explored area is the truth's: the footprints of the true poses on the scene's grid, whatever the belief
    from mapping.global_map import GlobalMap, MapConfig

    d = env.driver
    again = GlobalMap(d.grid.spec, MapConfig(fusion="max"))
    for p in d.trajectory:
        again.register(env.sense(p), p)
    assert len(d.trajectory) == 101
    assert info["explored_m2"] == pytest.approx(float((again.explored > 0.5).sum()) * d.grid.spec.resolution_m**2)


def test_the_map_level_footprint_explores_about_what_rendered_depth_explores():
    from ans_debit.training.policy import coverage_check

    row = coverage_check([SCENE], seed=0, steps=250)[0]
    # the same goals driven with rendered depth: the same floor seen, within a few percent of the scene's, and
    # the explored area within 15% (measured 1-4% at 500 steps; with every obstacle occluding, 20%)
    assert abs(row["map_level_coverage"] - row["simulator_coverage"]) < 0.06, row
    assert abs(row["difference_m2"]) < 0.15 * row["simulator_m2"], row
