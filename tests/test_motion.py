import math

import numpy as np
import pytest

from ans_debit.sim.motion import (
    Action,
    Actuation,
    MotionConfig,
    Odometry,
    OdometryConfig,
    from_episode_frame,
    step,
    to_episode_frame,
)
from ans_debit.sim.navgrid import navgrid_from_scene
from mapping.frames import Pose2D


def test_forward_and_turns(empty_room):
    g = navgrid_from_scene(empty_room)
    p = Pose2D(3.0, 2.0, 0.0)
    r = step(g, p, Action.MOVE_FORWARD)
    assert np.allclose([r.pose.x, r.pose.z], [3.0, 1.75]) and r.moved_m == 0.25 and not r.collided
    left = step(g, p, Action.TURN_LEFT).pose
    assert math.isclose(left.yaw, math.radians(10)) and (left.x, left.z) == (3.0, 2.0)
    assert math.isclose(step(g, p, Action.TURN_RIGHT).pose.yaw, -math.radians(10))
    assert step(g, p, Action.STOP).pose == p


def test_no_slide_stops_at_the_wall_and_slide_glides(empty_room):
    g = navgrid_from_scene(empty_room)
    # 0.2 m from the wall z = 0 facing it diagonally (yaw 45 deg: forward = (-0.707, -0.707))
    p = Pose2D(3.0, 0.3, math.radians(45))
    r = step(g, p, Action.MOVE_FORWARD)
    assert r.collided and r.moved_m < 0.25 and g.is_navigable(r.pose.x, r.pose.z)
    s = step(g, p, Action.MOVE_FORWARD, MotionConfig(allow_sliding=True))
    assert s.collided and s.moved_m > r.moved_m and g.is_navigable(s.pose.x, s.pose.z)
    assert s.pose.x < r.pose.x  # slid along the wall in -X


@pytest.mark.parametrize("slide", [False, True])
def test_agent_never_inside_an_obstacle_over_random_rollouts(apartment, slide):
    g = apartment.navgrid
    cfg = MotionConfig(allow_sliding=slide)
    rng = np.random.default_rng(7 + slide)
    for start in g.sample_navigable(rng, 6):
        p = Pose2D(start[0], start[1], rng.uniform(-math.pi, math.pi))
        for _ in range(300):
            a = rng.choice([1, 1, 1, 2, 3])
            p = step(g, p, a, cfg).pose
            assert g.is_navigable(p.x, p.z), p


def test_noise_free_odometry_tracks_the_episode_frame_pose(apartment):
    g = apartment.navgrid
    rng = np.random.default_rng(0)
    s = g.sample_navigable(rng, 1)[0]
    start = Pose2D(s[0], s[1], 1.0)
    odo = Odometry(OdometryConfig(noise_level=0.0), rng)
    p = start
    for _ in range(200):
        q = step(g, p, rng.choice([1, 1, 2, 3])).pose
        est = odo.update(p, q, 1)
        p = q
    truth = to_episode_frame(start, p)
    assert np.allclose(est, truth, atol=1e-9)
    assert np.allclose(from_episode_frame(start, truth), p)


def test_odometry_noise_scales_with_level(empty_room):
    g = navgrid_from_scene(empty_room)
    errs = {}
    for level in (0.5, 1.0, 2.0):
        e = []
        for k in range(300):
            odo = Odometry(OdometryConfig(model="parametric", noise_level=level), np.random.default_rng(k))
            a = Pose2D(1.0, 2.0, -math.pi / 2)  # facing +X
            b = step(g, a, Action.MOVE_FORWARD).pose
            est = odo.update(a, b, Action.MOVE_FORWARD)
            e.append(est.x - to_episode_frame(a, b).x)  # lateral error in the episode frame
        errs[level] = np.std(e)
    assert math.isclose(errs[1.0], 0.006, rel_tol=0.2)  # the documented lateral std
    assert 1.6 < errs[2.0] / errs[1.0] < 2.4 and 1.6 < errs[1.0] / errs[0.5] < 2.4


def _drive(cfg: OdometryConfig, k: int, steps: int = 100, grid=None):
    """Raw odometry against the true pose after ``steps`` random actions (60% forward), with the true motion
    integrated by hand from the actuation draws (no grid: nothing blocks)."""
    rng = np.random.default_rng(k)
    act = Actuation(cfg, MotionConfig(), np.random.default_rng([k, 1]))
    odo = Odometry(cfg, np.random.default_rng([k, 2]))
    p = Pose2D(0.0, 0.0, 0.0)
    for _ in range(steps):
        a = int(rng.choice([1, 2, 3], p=[0.6, 0.2, 0.2]))
        d = act.sample(a)
        f, left, dy = (
            d if d is not None else ((0.25, 0.0, 0.0) if a == 1 else (0.0, 0.0, math.radians(10 if a == 2 else -10)))
        )
        s, c = math.sin(p.yaw), math.cos(p.yaw)
        q = Pose2D(p.x - s * f - c * left, p.z - c * f + s * left, p.yaw + dy)
        est = odo.update(p, q, a)
        p = q
    return math.hypot(est.x - p.x, est.z - p.z), abs(math.degrees(math.remainder(est.yaw - p.yaw, 2 * math.pi)))


def test_locobot_drift_matches_the_ans_fits():
    # REFERENCE section 6: raw odometry from these fits drifts about 0.49 m (90th percentile 0.66 m) and 4.1 deg
    # after 100 steps of 60% forward
    m, deg = np.array([_drive(OdometryConfig(), k) for k in range(300)]).T
    assert 0.40 < m.mean() < 0.60 and 0.55 < np.percentile(m, 90) < 0.85
    assert 3.4 < deg.mean() < 4.8
    m2, deg2 = np.array([_drive(OdometryConfig(noise_level=0.5), k) for k in range(300)]).T
    assert 1.6 < m.mean() / m2.mean() < 2.4 and 1.6 < deg.mean() / deg2.mean() < 2.4
    for cfg in (OdometryConfig(model="none"), OdometryConfig(noise_level=0.0)):
        assert _drive(cfg, 0) == (0.0, 0.0) or max(_drive(cfg, 0)) < 1e-9


def test_locobot_actuation_draws():
    act = Actuation(OdometryConfig(), MotionConfig(), np.random.default_rng(0))
    fwd = np.array([act.sample(Action.MOVE_FORWARD) for _ in range(4000)])
    assert np.allclose(fwd.mean(0), [0.2456, 0.0020, math.radians(0.009)], atol=[2e-4, 2e-4, 1e-5])
    assert np.allclose(fwd.std(0), [0.0036, 0.0026, math.radians(0.007)], rtol=0.1)
    left = np.degrees(np.array([act.sample(Action.TURN_LEFT)[2] for _ in range(4000)]))
    right = np.degrees(np.array([act.sample(Action.TURN_RIGHT)[2] for _ in range(4000)]))
    assert abs(left.mean() - 11.26) < 0.05 and abs(right.mean() + 11.09) < 0.05
    assert abs(left.std() - 0.42) < 0.04 and abs(right.std() - 0.48) < 0.04
    # half the level: half the deviation from the commanded 10 deg
    half = Actuation(OdometryConfig(noise_level=0.5), MotionConfig(), np.random.default_rng(0))
    assert abs(np.degrees(np.mean([half.sample(Action.TURN_LEFT)[2] for _ in range(4000)])) - 10.63) < 0.05
    # other commanded sizes scale the means; the other models move exactly
    big = Actuation(OdometryConfig(), MotionConfig(forward_step_m=0.5), np.random.default_rng(0))
    assert abs(np.mean([big.sample(Action.MOVE_FORWARD)[0] for _ in range(2000)]) - 0.4912) < 5e-4
    for model in ("parametric", "none"):
        assert Actuation(OdometryConfig(model=model), MotionConfig(), np.random.default_rng(0)).sample(1) is None
    assert act.sample(Action.STOP) is None


def test_noisy_motion_stays_on_the_grid_and_turn_shifts_are_dropped_at_walls(apartment):
    g = apartment.navgrid
    rng = np.random.default_rng(3)
    act = Actuation(OdometryConfig(noise_level=3.0), MotionConfig(), rng)
    s = g.sample_navigable(rng, 1)[0]
    p = Pose2D(s[0], s[1], 0.0)
    for _ in range(400):
        a = int(rng.choice([1, 1, 2, 3]))
        d = act.sample(a)
        r = step(g, p, a, MotionConfig(), d)
        assert g.is_navigable(r.pose.x, r.pose.z)
        assert math.isclose(r.pose.yaw, math.remainder(p.yaw + d[2], 2 * math.pi), abs_tol=1e-12)
        if a != 1:
            assert not r.collided and (r.moved_m == 0.0) == ((r.pose.x, r.pose.z) == (p.x, p.z))
        p = r.pose


def test_a_turn_shift_into_a_wall_is_dropped(empty_room):
    g = navgrid_from_scene(empty_room)
    x0 = g.spec.cell_to_world(0, 0)[0]
    p = Pose2D(float(x0), 2.0, 0.0)
    while not g.is_navigable(p.x, p.z):
        p = Pose2D(p.x + 0.01, p.z, 0.0)
    r = step(g, p, Action.TURN_LEFT, MotionConfig(), (0.0, 0.5, math.radians(11)))  # 0.5 m to the left: -X
    assert (r.pose.x, r.pose.z) == (p.x, p.z) and math.isclose(r.pose.yaw, math.radians(11)) and r.moved_m == 0
    r = step(g, p, Action.TURN_LEFT, MotionConfig(), (0.0, -0.02, math.radians(11)))  # 2 cm to the right: free
    assert math.isclose(r.pose.x, p.x + 0.02) and r.moved_m == pytest.approx(0.02)
