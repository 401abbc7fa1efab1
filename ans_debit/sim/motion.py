"""Discrete motion on the navigable grid, and an odometry sensor with a parametric noise model.

Actions (habitat's ids): 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT, 4 LOOK_UP, 5 LOOK_DOWN.
MOVE_FORWARD moves the agent's centre ``forward_step_m`` along its heading. The straight segment is
checked against the navigable grid (which already holds the agent-radius clearance) every quarter cell:

- without sliding (DEBiT's setting, the default) the agent stops at the last free sample before the
  first blocked one, so it touches the obstacle and moves less than a full step (that is the collision
  signal the planner reads);
- with sliding, the blocked remainder of the step is projected on the grid axes and the larger free
  projection is taken, so the agent glides along walls.

The agent's centre is therefore never in a non-navigable cell.

Odometry noise model (LoCoBot-like magnitude, after the Gaussian fits reported with Active Neural SLAM).
Per step, the sensor integrates the true displacement (dx_forward, dx_left, dyaw in the agent frame) plus
independent Gaussian errors, scaled by ``noise_level`` (0 = noise-free, 1 = nominal):

==============  =====================  =====================  ======================
action          forward error std (m)  lateral error std (m)  yaw error std (deg)
==============  =====================  =====================  ======================
MOVE_FORWARD    0.0125 + 0.02 * |d|    0.006                  0.6
TURN_L/R        0.002                  0.002                  1.5
STOP/LOOK       0                      0                      0
==============  =====================  =====================  ======================

where ``|d|`` is the distance actually moved. Errors accumulate: the sensor pose drifts like a real
wheel-odometry estimate. The pose is reported in the episode frame (start pose = (0, 0, 0)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from mapping.frames import Pose2D, from_episode_frame, to_episode_frame, wrap_angle  # noqa: F401 (re-exported)

if TYPE_CHECKING:
    from .navgrid import NavGrid


class Action(IntEnum):
    STOP = 0
    MOVE_FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3
    LOOK_UP = 4
    LOOK_DOWN = 5


@dataclass(frozen=True)
class MotionConfig:
    """Agent actuation."""

    forward_step_m: float = 0.25
    """MOVE_FORWARD distance (metres)."""
    turn_angle_deg: float = 10.0
    """TURN_LEFT / TURN_RIGHT angle (degrees)."""
    tilt_angle_deg: float = 30.0
    """LOOK_UP / LOOK_DOWN camera pitch step (degrees)."""
    max_tilt_deg: float = 60.0
    """Camera pitch limit either way (degrees)."""
    allow_sliding: bool = False
    """Slide along obstacles instead of stopping at them."""


@dataclass(frozen=True)
class OdometryConfig:
    """Odometry sensor noise (see the module docstring for the model)."""

    noise_level: float = 1.0
    """Scale of all error standard deviations (0 = noise-free, 1 = LoCoBot-like)."""
    forward_std_m: float = 0.0125
    forward_std_per_m: float = 0.02
    lateral_std_m: float = 0.006
    forward_yaw_std_deg: float = 0.6
    turn_pos_std_m: float = 0.002
    turn_yaw_std_deg: float = 1.5


class StepResult(tuple):
    """(pose, moved_m, collided)."""

    __slots__ = ()

    def __new__(cls, pose: Pose2D, moved_m: float, collided: bool):
        return super().__new__(cls, (pose, moved_m, collided))

    pose = property(lambda self: self[0])
    moved_m = property(lambda self: self[1])
    collided = property(lambda self: self[2])


def step(grid: NavGrid, pose: Pose2D, action: int, config: MotionConfig = MotionConfig()) -> StepResult:
    """Apply one action to ``pose`` on ``grid``. Camera tilt actions do not change the pose."""
    action = Action(int(action))
    if action == Action.TURN_LEFT:
        return StepResult(
            Pose2D(pose.x, pose.z, float(wrap_angle(pose.yaw + math.radians(config.turn_angle_deg)))), 0.0, False
        )
    if action == Action.TURN_RIGHT:
        return StepResult(
            Pose2D(pose.x, pose.z, float(wrap_angle(pose.yaw - math.radians(config.turn_angle_deg)))), 0.0, False
        )
    if action != Action.MOVE_FORWARD:
        return StepResult(pose, 0.0, False)
    fx, fz = -math.sin(pose.yaw), -math.cos(pose.yaw)
    d = config.forward_step_m
    res = grid.spec.resolution_m
    n = max(2, int(math.ceil(d / (res / 4))) + 1)
    ts = np.linspace(0.0, d, n)
    ok = grid.is_navigable(pose.x + ts * fx, pose.z + ts * fz)
    if ok.all():
        return StepResult(Pose2D(pose.x + d * fx, pose.z + d * fz, pose.yaw), d, False)
    first_bad = int(np.argmin(ok))
    if first_bad == 0:  # should not happen: the agent is always on a navigable cell
        return StepResult(pose, 0.0, True)
    t_ok = float(ts[first_bad - 1])
    x, z = pose.x + t_ok * fx, pose.z + t_ok * fz
    if config.allow_sliding:
        rem = d - t_ok
        best = (x, z)
        best_len = 0.0
        for ax, az in ((fx * rem, 0.0), (0.0, fz * rem)):
            m = max(2, int(math.ceil(abs(ax + az) / (res / 4))) + 1)
            s = np.linspace(0.0, 1.0, m)
            okk = grid.is_navigable(x + s * ax, z + s * az)
            k = len(s) if okk.all() else int(np.argmin(okk))
            if k >= 2:
                length = float(s[k - 1]) * abs(ax + az)
                if length > best_len:
                    best_len = length
                    best = (x + s[k - 1] * ax, z + s[k - 1] * az)
        x, z = best
    moved = math.hypot(x - pose.x, z - pose.z)
    return StepResult(Pose2D(float(x), float(z), pose.yaw), moved, True)


class Odometry:
    """Integrates noisy per-step displacements into a pose estimate in the episode frame."""

    def __init__(self, config: OdometryConfig, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.pose = Pose2D(0.0, 0.0, 0.0)

    def reset(self) -> Pose2D:
        self.pose = Pose2D(0.0, 0.0, 0.0)
        return self.pose

    def update(self, before: Pose2D, after: Pose2D, action: int) -> Pose2D:
        """Integrate the true motion ``before -> after`` (world poses) plus noise."""
        c = self.config
        # true displacement in the agent frame at `before`: forward along -Z, left along -X
        dxw, dzw = after.x - before.x, after.z - before.z
        fwd = -math.sin(before.yaw) * dxw - math.cos(before.yaw) * dzw
        left = -math.cos(before.yaw) * dxw + math.sin(before.yaw) * dzw
        dyaw = float(wrap_angle(after.yaw - before.yaw))
        lvl = c.noise_level
        if lvl > 0:
            a = int(action)
            if a == Action.MOVE_FORWARD:
                sf, sl, sy = c.forward_std_m + c.forward_std_per_m * abs(fwd), c.lateral_std_m, c.forward_yaw_std_deg
            elif a in (Action.TURN_LEFT, Action.TURN_RIGHT):
                sf, sl, sy = c.turn_pos_std_m, c.turn_pos_std_m, c.turn_yaw_std_deg
            else:
                sf = sl = sy = 0.0
            e = self.rng.standard_normal(3)
            fwd += lvl * sf * e[0]
            left += lvl * sl * e[1]
            dyaw += lvl * math.radians(sy) * e[2]
        p = self.pose
        x = p.x - math.sin(p.yaw) * fwd - math.cos(p.yaw) * left
        z = p.z - math.cos(p.yaw) * fwd + math.sin(p.yaw) * left
        self.pose = Pose2D(x, z, float(wrap_angle(p.yaw + dyaw)))
        return self.pose
