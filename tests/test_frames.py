import math

import numpy as np
import pytest

from mapping.frames import (
    GridSpec,
    Pose2D,
    agent_to_frame,
    camera_rotation,
    camera_to_world,
    focal_length_px,
    forward_vector,
    from_episode_frame,
    pixel_rays,
    quat_to_yaw,
    relative_transform,
    rot_x,
    rot_y,
    to_episode_frame,
    wrap_angle,
    yaw_to_quat,
)


@pytest.mark.parametrize("yaw", np.linspace(-3.1, 3.1, 13))
def test_quat_yaw_round_trip(yaw):
    assert math.isclose(quat_to_yaw(yaw_to_quat(yaw)), yaw, abs_tol=1e-9)


def test_quat_to_yaw_matches_rotation_of_minus_z():
    # habitat: a quaternion's yaw is the heading of R @ (0, 0, -1)
    for yaw in (0.3, -2.0, 1.5):
        f = rot_y(yaw) @ np.array([0, 0, -1.0])
        assert np.allclose(f, forward_vector(yaw))
        assert math.isclose(math.atan2(-f[0], -f[2]), quat_to_yaw(yaw_to_quat(yaw)), abs_tol=1e-9)


def test_zero_yaw_looks_down_minus_z_and_left_turn_goes_to_minus_x():
    assert np.allclose(forward_vector(0.0), [0, 0, -1])
    assert np.allclose(forward_vector(math.pi / 2), [-1, 0, 0])


def test_camera_axes():
    R = camera_rotation(0.0)
    assert np.allclose(R @ [0, 0, 1], [0, 0, -1])  # optical axis = forward
    assert np.allclose(R @ [1, 0, 0], [1, 0, 0])  # x right
    assert np.allclose(R @ [0, 1, 0], [0, -1, 0])  # y down
    up = camera_rotation(0.0, math.radians(30)) @ [0, 0, 1]
    assert up[1] > 0.49  # positive pitch looks up
    for yaw in (0.5, -1.2):
        assert np.allclose(camera_rotation(yaw) @ [0, 0, 1], forward_vector(yaw))
        assert np.allclose(np.linalg.det(camera_rotation(yaw, 0.3)), 1.0)


def test_relative_transform_against_explicit_inverse():
    A = camera_to_world(1.0, 2.0, 0.4, 1.25, 0.1)
    B = camera_to_world(-0.5, 3.0, -1.1, 0.9, -0.2)
    assert np.allclose(relative_transform(A, B), np.linalg.inv(A) @ B)


def test_pixel_rays_centre_and_fov():
    r = pixel_rays(112, 112, 90.0)
    assert r.shape == (112 * 112, 3)
    assert math.isclose(focal_length_px(112, 90.0), 56.0)
    # the left edge of the image is at 45 degrees
    assert math.isclose(abs(r[0, 0]), (56 - 0.5) / 56)
    with pytest.raises(ValueError, match="hfov"):
        focal_length_px(112, 0.0)


def test_grid_round_trip_and_axes():
    g = GridSpec(-1.0, 2.0, 0.05, 100, 80)
    r, c = g.world_to_cell(-1.0 + 0.05 * 10.2, 2.0 + 0.05 * 30.7)
    assert (r, c) == (30, 10)
    x, z = g.cell_to_world(30, 10)
    assert g.world_to_cell(x, z) == (30, 10)
    # rows grow with +Z, columns with +X
    assert g.world_to_cell(x, z + 0.05) == (31, 10)
    assert g.world_to_cell(x + 0.05, z) == (30, 11)


def test_wrap_angle():
    assert math.isclose(wrap_angle(3 * math.pi / 2), -math.pi / 2)
    assert np.allclose(wrap_angle(np.array([0.0, 2 * math.pi + 0.1])), [0.0, 0.1])
    assert Pose2D(1, 2, 3).yaw == 3


def test_focal_length_bounds_and_values():
    assert math.isclose(focal_length_px(100, 60.0), 50.0 / math.tan(math.radians(30.0)))
    focal_length_px(64, 1.0)
    focal_length_px(64, 178.9)
    for bad in (0.999, 179.0, -5.0):
        with pytest.raises(ValueError, match="outside"):
            focal_length_px(64, bad)


def test_camera_to_world_places_the_camera_above_the_floor():
    T = camera_to_world(1.5, -2.0, 0.0, 1.25, 0.0, floor_y=0.3)
    assert np.allclose(T[:3, 3], [1.5, 1.55, -2.0]) and np.allclose(T[3], [0, 0, 0, 1])
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]))


def test_rotations_by_hand():
    assert np.allclose(rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(rot_x(math.pi / 2) @ [0, 0, 1], [0, -1, 0])
    assert np.allclose(rot_y(math.pi / 2) @ [0, 0, -1], [-1, 0, 0])  # a left turn from -Z faces -X
    assert np.allclose(rot_y(math.pi / 2) @ [1, 0, 0], [0, 0, -1])


def test_quaternions_need_not_be_unit_and_zero_is_refused():
    q = np.array(yaw_to_quat(0.7))
    assert math.isclose(quat_to_yaw(3.0 * q), 0.7, abs_tol=1e-12)
    assert yaw_to_quat(0.0) == [0.0, 0.0, 0.0, 1.0]
    assert np.allclose(yaw_to_quat(math.pi), [0, 1, 0, 0], atol=1e-12)
    # a tilted quaternion: the yaw is the heading of its -Z axis
    tilt = np.array([math.sin(0.2), 0.0, 0.0, math.cos(0.2)])  # 0.4 rad about +X: -Z still points along -Z
    assert abs(quat_to_yaw(tilt)) < 1e-12
    with pytest.raises(ValueError, match="zero norm"):
        quat_to_yaw([0, 0, 0, 0])


def test_wrap_angle_edges():
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(-math.pi) == -math.pi
    assert math.isclose(wrap_angle(-3 * math.pi / 2), math.pi / 2)
    assert np.allclose(wrap_angle(np.array([math.pi, 7.0])), [-math.pi, 7.0 - 2 * math.pi])


def test_grid_cells_outside_and_arrays():
    g = GridSpec(-1.0, 2.0, 0.05, 100, 80)
    assert g.world_to_cell(-1.001, 1.999) == (-1, -1)
    rows, cols = g.world_to_cell(np.array([-1.0, 2.99]), np.array([2.0, 6.99]))
    assert rows.tolist() == [0, 99] and cols.tolist() == [0, 79]
    assert g.in_bounds(rows, cols).tolist() == [True, True]
    assert g.in_bounds(np.array([100, 0, -1, 5]), np.array([0, 80, 0, -1])).tolist() == [False] * 4
    x, z = g.cell_to_world(np.array([0, 99]), np.array([0, 79]))
    assert np.allclose(x, [-0.975, 2.975]) and np.allclose(z, [2.025, 6.975])
    assert g.shape == (100, 80)


def test_episode_frame_by_hand_and_round_trip():
    start = Pose2D(1.0, 2.0, math.pi / 2)  # facing -X
    ahead = Pose2D(0.0, 2.0, math.pi / 2)  # 1 m ahead of the start, same heading
    e = to_episode_frame(start, ahead)
    assert np.allclose(e, [0.0, -1.0, 0.0], atol=1e-12)  # ahead is -Z in the episode frame
    right = to_episode_frame(start, Pose2D(1.0, 1.0, 0.0))  # 1 m to the right of a start facing -X is -Z
    assert np.allclose(right, [1.0, 0.0, -math.pi / 2], atol=1e-12)
    p = Pose2D(-3.2, 0.4, 2.9)
    assert np.allclose(from_episode_frame(start, to_episode_frame(start, p)), p)


def test_agent_to_frame_scalars_and_arrays():
    pose = Pose2D(1.0, -1.0, math.pi / 2)
    assert agent_to_frame(pose, 2.0, 0.5) == pytest.approx((-1.0, -1.5))
    x, z = agent_to_frame(pose, np.array([2.0, 0.0]), np.array([0.5, 1.0]))
    assert np.allclose(x, [-1.0, 1.0]) and np.allclose(z, [-1.5, -2.0])


def test_pixel_rays_are_row_major():
    r = pixel_rays(4, 2, 90.0)
    f = 2.0
    assert np.allclose(r[1], [(1.5 - 2) / f, (0.5 - 1) / f, 1.0]) and np.allclose(r[4], [(0.5 - 2) / f, 0.25, 1.0])


def test_quaternion_scale_and_roll_do_not_change_the_yaw():
    import math as m

    def mul(a, b):  # Hamilton product of [x, y, z, w] quaternions
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]

    roll = [0.0, 0.0, m.sin(0.15), m.cos(0.15)]  # 0.3 rad about the camera's -Z axis: the heading stays
    q = np.array(mul(yaw_to_quat(0.7), roll))
    assert abs(q[2]) > 0.1 and math.isclose(quat_to_yaw(q), 0.7, abs_tol=1e-9)
    assert math.isclose(quat_to_yaw(2.5 * q), 0.7, abs_tol=1e-9) and math.isclose(
        quat_to_yaw(0.2 * q), 0.7, abs_tol=1e-9
    )


def test_odd_image_sizes():
    assert math.isclose(focal_length_px(101, 90.0), 50.5)
    r = pixel_rays(5, 3, 90.0)
    f = 2.5
    assert np.allclose(r[0], [(0.5 - 2.5) / f, (0.5 - 1.5) / f, 1.0]) and np.allclose(r[7], [0.0, 0.0, 1.0])


def test_grid_scalars_are_python_numbers_and_bounds_are_strict():
    g = GridSpec(-1.0, 2.0, 0.05, 100, 80)
    r, c = g.world_to_cell(0.0, 3.0)
    assert type(r) is int and type(c) is int and (r, c) == (20, 20)
    x, z = g.cell_to_world(20, 20)
    assert type(x) is float and type(z) is float
    assert g.in_bounds(np.array([5, 5, 105]), np.array([85, 79, 5])).tolist() == [False, True, False]
    assert hash(g) == hash(GridSpec(-1.0, 2.0, 0.05, 100, 80))  # frozen: hashable and immutable
    with pytest.raises(AttributeError):
        g.rows = 3


def test_camera_to_world_defaults_to_a_floor_at_zero():
    T = camera_to_world(0.0, 0.0, 0.0, 1.25)
    assert T[1, 3] == 1.25


def test_agent_to_frame_at_a_generic_heading():
    yaw = 0.5
    pose = Pose2D(0.3, -0.2, yaw)
    x, z = agent_to_frame(pose, 2.0, 0.7)
    # forward (-sin, -cos), right (cos, -sin), written out
    assert math.isclose(x, 0.3 - 2.0 * math.sin(yaw) + 0.7 * math.cos(yaw))
    assert math.isclose(z, -0.2 - 2.0 * math.cos(yaw) - 0.7 * math.sin(yaw))


def test_scalar_paths_return_python_floats():
    assert type(wrap_angle(1.0)) is float and isinstance(wrap_angle(np.array([1.0])), np.ndarray)
    x, z = agent_to_frame(Pose2D(0.0, 0.0, 0.3), 1.0, 0.0)
    assert type(x) is float and type(z) is float
    T = camera_to_world(0.0, 0.0, 0.0, 1.25)  # default pitch 0: the camera's axes are the world's, y and z flipped
    assert np.allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]))
    for bad in (179.5, 200.0):
        with pytest.raises(ValueError):
            focal_length_px(64, bad)
