import math

import numpy as np
import pytest

from ans_debit.sim.motion import (
    Action,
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
            odo = Odometry(OdometryConfig(noise_level=level), np.random.default_rng(k))
            a = Pose2D(1.0, 2.0, -math.pi / 2)  # facing +X
            b = step(g, a, Action.MOVE_FORWARD).pose
            est = odo.update(a, b, Action.MOVE_FORWARD)
            e.append(est.x - to_episode_frame(a, b).x)  # lateral error in the episode frame
        errs[level] = np.std(e)
    assert math.isclose(errs[1.0], 0.006, rel_tol=0.2)  # the documented lateral std
    assert 1.6 < errs[2.0] / errs[1.0] < 2.4 and 1.6 < errs[1.0] / errs[0.5] < 2.4
