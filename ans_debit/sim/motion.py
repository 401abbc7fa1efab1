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

Noise (``OdometryConfig.model``, the run's ``--noise``), scaled by ``noise_level`` (0 = noise-free):

- ``locobot`` (the default): Active Neural SLAM's LoCoBot fits (REFERENCE section 6). *Actuation* noise: the
  agent does not move as commanded; a commanded step or turn becomes the displacement (forward, left, yaw)
  drawn below, which then moves the agent on the grid (collisions included). *Sensor* noise: the odometry
  reading is the actual displacement plus a second draw. Per action, mean +- std (forward / left in m, yaw
  in deg; at level l every deviation from the commanded motion, mean offset and std, is multiplied by l):

  ==============  =================================================  ===========================================
  action          actuation (actual motion)                          sensor (reading - actual)
  ==============  =================================================  ===========================================
  MOVE_FORWARD    0.2456 +- 0.0036, 0.0020 +- 0.0026, 0.009 +- 0.007   0 +- 0.0027, 0 +- 0.0023, 0
  TURN_LEFT       0 +- 0.005, 0.020 +- 0.005, 11.26 +- 0.42           0 +- 0.002, 0.0196 +- 0.002, 0.198 +- 0.084
  TURN_RIGHT      0 +- 0.005, -0.020 +- 0.005, -11.09 +- 0.48         0 +- 0.002, -0.0196 +- 0.002, 0.008 +- 0.083
  ==============  =================================================  ===========================================

  for the default 0.25 m step and 10 deg turn (other commanded sizes scale the means). The fits give
  magnitudes for the turns' lateral shifts; they are taken towards the side of the turn, with a 5 mm (2 mm)
  spread. The sensor's yaw bias (+0.2 deg per left turn) is what makes raw odometry drift: over 100 steps
  of 60% forward, about 0.5 m and 4 deg (REFERENCE; ``tests/test_motion.py`` measures it).
- ``parametric``: the project's first model, sensor noise only (the agent moves exactly as commanded); per
  step independent Gaussian errors:

  ==============  =====================  =====================  ======================
  action          forward error std (m)  lateral error std (m)  yaw error std (deg)
  ==============  =====================  =====================  ======================
  MOVE_FORWARD    0.0125 + 0.02 * |d|    0.006                  0.6
  TURN_L/R        0.002                  0.002                  1.5
  STOP/LOOK       0                      0                      0
  ==============  =====================  =====================  ======================

  where ``|d|`` is the distance actually moved.
- ``none``: exact motion, exact odometry.

Errors accumulate: the sensor pose drifts like a real wheel-odometry estimate. The pose is reported in the
episode frame (start pose = (0, 0, 0)).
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


NOISE_MODELS = ("locobot", "parametric", "none")


@dataclass(frozen=True)
class OdometryConfig:
    """Actuation and odometry sensor noise (see the module docstring for the models)."""

    model: str = "locobot"
    """locobot (ANS's LoCoBot fits: actuation and sensor noise), parametric (sensor noise only) or none."""
    noise_level: float = 1.0
    """Scale of the model's errors (0 = noise-free, 1 = the model's nominal magnitude)."""
    forward_std_m: float = 0.0125
    """parametric: forward error std of MOVE_FORWARD, constant part (m)..."""
    forward_std_per_m: float = 0.02
    """...plus this per metre moved."""
    lateral_std_m: float = 0.006
    """parametric: lateral error std of MOVE_FORWARD (m)."""
    forward_yaw_std_deg: float = 0.6
    """parametric: yaw error std of MOVE_FORWARD (deg)."""
    turn_pos_std_m: float = 0.002
    """parametric: forward and lateral error std of a turn (m)."""
    turn_yaw_std_deg: float = 1.5
    """parametric: yaw error std of a turn (deg)."""

    @property
    def active(self) -> bool:
        return self.model != "none" and self.noise_level > 0


# (mean, std) of (forward m, left m, yaw deg) for the default 0.25 m step and 10 deg turn (module docstring)
LOCOBOT_ACTUATION = {
    1: ((0.2456, 0.0020, 0.009), (0.0036, 0.0026, 0.007)),
    2: ((0.0, 0.020, 11.26), (0.005, 0.005, 0.42)),
    3: ((0.0, -0.020, -11.09), (0.005, 0.005, 0.48)),
}
LOCOBOT_SENSOR = {
    1: ((0.0, 0.0, 0.0), (0.0027, 0.0023, 0.0)),
    2: ((0.0, 0.0196, 0.198), (0.002, 0.002, 0.084)),
    3: ((0.0, -0.0196, 0.008), (0.002, 0.002, 0.083)),
}


class StepResult(tuple):
    """(pose, moved_m, collided)."""

    __slots__ = ()

    def __new__(cls, pose: Pose2D, moved_m: float, collided: bool):
        return super().__new__(cls, (pose, moved_m, collided))

    pose = property(lambda self: self[0])
    moved_m = property(lambda self: self[1])
    collided = property(lambda self: self[2])


def _free_length(grid: NavGrid, x: float, z: float, dx: float, dz: float, length: float) -> float:
    """How far the agent's centre gets from (x, z) along the unit direction (dx, dz), up to ``length``:
    the last free sample (every quarter cell) before the first blocked one."""
    n = max(2, int(math.ceil(length / (grid.spec.resolution_m / 4))) + 1)
    ts = np.linspace(0.0, length, n)
    ok = grid.is_navigable(x + ts * dx, z + ts * dz)
    if ok.all():
        return length
    first_bad = int(np.argmin(ok))
    return float(ts[first_bad - 1]) if first_bad > 0 else 0.0


def step(
    grid: NavGrid,
    pose: Pose2D,
    action: int,
    config: MotionConfig = MotionConfig(),
    displacement: tuple[float, float, float] | None = None,
) -> StepResult:
    """Apply one action to ``pose`` on ``grid``. Camera tilt actions do not change the pose.

    ``displacement`` (forward m, left m, yaw rad in the agent frame; ``Actuation.sample``) is the motion the
    action really makes under actuation noise; None: exactly as commanded. A turn's small shift is dropped
    where it would leave the navigable grid."""
    action = Action(int(action))
    if action not in (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT):
        return StepResult(pose, 0.0, False)
    if displacement is None:
        turn = math.radians(config.turn_angle_deg)
        displacement = {
            Action.MOVE_FORWARD: (config.forward_step_m, 0.0, 0.0),
            Action.TURN_LEFT: (0.0, 0.0, turn),
            Action.TURN_RIGHT: (0.0, 0.0, -turn),
        }[action]
    fwd, left, dyaw = (float(v) for v in displacement)
    d = math.hypot(fwd, left)
    yaw = float(wrap_angle(pose.yaw + dyaw))
    if d == 0.0:
        return StepResult(Pose2D(pose.x, pose.z, yaw), 0.0, False)
    # world direction of (forward, left): forward is -Z at yaw 0, left is -X
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    fx, fz = (-s * fwd - c * left) / d, (-c * fwd + s * left) / d
    t_ok = _free_length(grid, pose.x, pose.z, fx, fz, d)
    if action != Action.MOVE_FORWARD:
        if t_ok < d:  # a turn against a wall: no shift
            return StepResult(Pose2D(pose.x, pose.z, yaw), 0.0, False)
        return StepResult(Pose2D(pose.x + d * fx, pose.z + d * fz, yaw), d, False)
    if t_ok == d:
        return StepResult(Pose2D(pose.x + d * fx, pose.z + d * fz, yaw), d, False)
    x, z = pose.x + t_ok * fx, pose.z + t_ok * fz
    if config.allow_sliding:
        rem = d - t_ok
        best, best_len = (x, z), 0.0
        for ax, az in ((fx * rem, 0.0), (0.0, fz * rem)):
            size = abs(ax + az)
            if size == 0.0:
                continue
            length = _free_length(grid, x, z, ax / size, az / size, size)
            if length > best_len:
                best_len, best = length, (x + ax / size * length, z + az / size * length)
        x, z = best
    moved = math.hypot(x - pose.x, z - pose.z)
    return StepResult(Pose2D(float(x), float(z), yaw), moved, True)


class Actuation:
    """What a commanded action really does (module docstring): ``sample(action)`` is the displacement
    (forward m, left m, yaw rad) for ``step``; None when the model moves the agent exactly."""

    def __init__(self, config: OdometryConfig, motion: MotionConfig, rng: np.random.Generator):
        self.config, self.motion, self.rng = config, motion, rng

    def sample(self, action: int) -> tuple[float, float, float] | None:
        a = int(action)
        if self.config.model != "locobot" or not self.config.active or a not in LOCOBOT_ACTUATION:
            return None
        (mf, ml, my), (sf, sl, sy) = LOCOBOT_ACTUATION[a]
        m = self.motion
        if a == Action.MOVE_FORWARD:
            scale = m.forward_step_m / 0.25
            nominal = (m.forward_step_m, 0.0, 0.0)
            mean = (mf * scale, ml * scale, my)
        else:
            scale = m.turn_angle_deg / 10.0
            sign = 1.0 if a == Action.TURN_LEFT else -1.0
            nominal = (0.0, 0.0, sign * m.turn_angle_deg)
            mean = (mf, ml, my * scale)
        e = self.rng.standard_normal(3)
        lvl = self.config.noise_level
        out = [n + lvl * (mu - n + sd * x) for n, mu, sd, x in zip(nominal, mean, (sf, sl, sy), e)]
        return out[0], out[1], math.radians(out[2])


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
        a = int(action)
        if c.active and c.model == "locobot" and a in LOCOBOT_SENSOR:
            (mf, ml, my), (sf, sl, sy) = LOCOBOT_SENSOR[a]
            e = self.rng.standard_normal(3)
            fwd += lvl * (mf + sf * e[0])
            left += lvl * (ml + sl * e[1])
            dyaw += lvl * math.radians(my + sy * e[2])
        elif c.active and c.model == "parametric":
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
