import math

import numpy as np
import pytest

from mapping.frames import (
    GridSpec,
    Pose2D,
    camera_rotation,
    camera_to_world,
    focal_length_px,
    forward_vector,
    pixel_rays,
    quat_to_yaw,
    relative_transform,
    rot_y,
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
