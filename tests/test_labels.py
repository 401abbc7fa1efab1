import math

import numpy as np

from ans_debit.sim.labels import relative_pose, visibility
from ans_debit.sim.render import CameraConfig, Renderer
from mapping.frames import camera_to_world


def test_relative_pose_known_cases():
    A = camera_to_world(1.0, 2.0, 0.3, 1.25)
    t, R = relative_pose(A, A)
    assert np.allclose(t, 0) and np.allclose(R, np.eye(3))
    # goal 1 m straight ahead of the current camera (yaw 0 looks along -Z)
    cur = camera_to_world(0.0, 0.0, 0.0, 1.25)
    goal = camera_to_world(0.0, -1.0, 0.0, 1.25)
    t, R = relative_pose(cur, goal)
    assert np.allclose(t, [0, 0, 1]) and np.allclose(R, np.eye(3))
    # goal 2 m to the right (+X) and 0.5 m lower
    t, _ = relative_pose(cur, camera_to_world(2.0, 0.0, 0.0, 0.75))
    assert np.allclose(t, [2.0, 0.5, 0.0])  # camera y points down
    # goal camera turned 90 deg left: its optical axis is the current camera's -x
    _, R = relative_pose(cur, camera_to_world(0.0, 0.0, math.pi / 2, 1.25))
    assert np.allclose(R @ [0, 0, 1], [-1, 0, 0])


def _frame(r, x, z, yaw, pitch=0.0):
    T = camera_to_world(x, z, yaw, 1.25, math.radians(pitch))
    return T, r.render_T(T, CameraConfig())


def test_visibility_same_view_is_one_and_facing_away_is_zero(empty_room):
    r = Renderer(empty_room)
    Tg, g = _frame(r, 3.0, 2.0, 0.0)
    assert visibility(g.depth, 90, Tg, g.depth, 90, Tg).v == 1.0
    Ta, a = _frame(r, 3.0, 2.0, math.pi)
    assert visibility(g.depth, 90, Tg, a.depth, 90, Ta).v == 0.0


def test_visibility_partial_overlap_and_asymmetry(empty_room):
    r = Renderer(empty_room)
    Tg, g = _frame(r, 3.0, 2.0, 0.0)
    T45, c = _frame(r, 3.0, 2.0, math.radians(45))  # half of the 90 deg FOV overlaps
    v = visibility(g.depth, 90, Tg, c.depth, 90, T45).v
    assert 0.3 < v < 0.7
    # stepping back keeps the whole goal view visible; the reverse is not true
    Tb, b = _frame(r, 3.0, 3.5, 0.0)
    assert visibility(g.depth, 90, Tg, b.depth, 90, Tb).v > 0.95
    assert visibility(b.depth, 90, Tb, g.depth, 90, Tg).v < 0.9


def test_visibility_occlusion(empty_room):
    from tests.conftest import box_room

    blocked = box_room(obstacles=[((2.0, 0.0, 1.0), (4.0, 2.7, 1.2))])  # a wall panel between
    r = Renderer(blocked)
    Tg, g = _frame(r, 3.0, 0.6, 0.0)  # goal camera in front of the panel (between panel and wall z=0)
    Tc, c = _frame(r, 3.0, 3.5, 0.0)  # current camera behind the panel
    assert visibility(g.depth, 90, Tg, c.depth, 90, Tc).v < 0.35
    r0 = Renderer(empty_room)
    _, g0 = _frame(r0, 3.0, 0.6, 0.0)
    _, c0 = _frame(r0, 3.0, 3.5, 0.0)
    assert visibility(g0.depth, 90, Tg, c0.depth, 90, Tc).v > 0.95


def test_depth_holes_and_points_just_behind_the_camera_are_never_visible():
    """Readings within the depth tolerance (5 cm + 3%) of zero: a goal point 4 cm away seen at a hole (depth
    0) is not confirmed, nor is a goal point 1 cm behind the current camera, even though its mirrored
    projection lands inside the image on a reading 3 cm away."""
    goal = camera_to_world(0.0, 0.0, 0.0, 1.25)
    near = np.full((48, 64), 0.04, np.float32)
    assert visibility(near, 90.0, goal, np.zeros((48, 64), np.float32), 90.0, goal).v == 0.0
    assert visibility(near, 90.0, goal, near, 90.0, goal).v == 1.0  # the same view: all visible
    close = np.full((48, 64), 0.02, np.float32)  # 2 cm away, seen where the current reading is invalid (< 0)
    assert visibility(close, 90.0, goal, np.full((48, 64), -0.01, np.float32), 90.0, goal).v == 0.0
    behind = camera_to_world(0.0, 0.0, math.pi, 1.25)  # the goal camera turned round, same centre
    tiny = np.full((48, 64), 0.01, np.float32)
    assert visibility(tiny, 90.0, goal, np.full((48, 64), 0.03, np.float32), 90.0, behind).v == 0.0
    # invalid (negative) goal readings are not points behind the goal camera, even for a camera facing there
    invalid = np.full((48, 64), -0.5, np.float32)
    assert visibility(invalid, 90.0, goal, np.full((48, 64), 0.5, np.float32), 90.0, behind).v == 0.0
    # goal holes (depth 0) are not the goal camera's centre, even for a camera 2 m behind that sees it there
    back = camera_to_world(0.0, 2.0, 0.0, 1.25)
    assert (
        visibility(np.zeros((48, 64), np.float32), 90.0, goal, np.full((48, 64), 2.0, np.float32), 90.0, back).v == 0.0
    )
