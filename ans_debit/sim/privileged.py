"""The privileged handle: the one way ground truth reaches an agent's components.

Only components that are oracles by name (``gt``, ``oracle``; ``ans_debit.agent.components`` marks them) are
given a handle; every other component sees the agent's sensors and nothing else. The runner makes one
handle per environment (``EnvPrivileged``); it reads the environment's current state on each call.

What a handle answers, all in the episode frame (``mapping.frames``: the start pose is (0, 0, 0)):

- ``true_pose()``: the agent's true pose;
- ``goal_labels()``: the goal's relative pose and visibility v* (``perception.types.RPEV``), computed
  from the simulator's depth at the current step;
- ``obstacle_map(spec)``: the scene's true obstacle map (everything that is not free floor) resampled on
  a grid ``spec`` of the episode frame;
- ``scene_bounds()``: the scene's axis-aligned bounds in world coordinates;
- ``goal_footprint(spec)``: the Instance-ImageNav goal object's true footprint on a grid ``spec``.

The shortest-path oracle agent reads the world directly through ``world_pose()``, ``navgrid()``,
``goal_distance()``, ``goal_field()`` and ``motion()``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from mapping.frames import GridSpec, Pose2D
from perception.types import RPEV


class Privileged(Protocol):
    def true_pose(self) -> Pose2D: ...

    def goal_labels(self) -> RPEV: ...

    def obstacle_map(self, spec: GridSpec) -> np.ndarray: ...

    def scene_bounds(self) -> tuple[np.ndarray, np.ndarray]: ...


class EnvPrivileged:
    """The privileged handle of an ``ImageNavEnv`` (or subclass)."""

    def __init__(self, env):
        self._env = env

    def true_pose(self) -> Pose2D:
        return self._env.episode_frame_pose()

    def goal_labels(self) -> RPEV:
        lab = self._env.goal_labels()
        return RPEV(np.asarray(lab["t"], float), np.asarray(lab["R"], float), float(lab["visibility"]))

    def _on_grid(self, mask: np.ndarray, spec: GridSpec) -> np.ndarray:
        """(rows, cols) bool: a navigation-grid mask resampled on a grid ``spec`` of the episode frame (cell
        centres; False outside the scene)."""
        from .motion import from_episode_frame

        env = self._env
        rows, cols = np.mgrid[0 : spec.rows, 0 : spec.cols]
        x, z = spec.cell_to_world(rows.ravel(), cols.ravel())
        wx, wz, _ = from_episode_frame(env.start_pose, Pose2D(x, z, 0.0))
        r, c = env.grid.spec.world_to_cell(wx, wz)
        ok = env.grid.spec.in_bounds(r, c)
        out = np.zeros(len(x), bool)
        out[ok] = mask[r[ok], c[ok]]
        return out.reshape(spec.shape)

    def obstacle_map(self, spec: GridSpec) -> np.ndarray:
        """(rows, cols) float32 in {0, 1}: 1 where the scene has no free floor (outside the scene too)."""
        return (~self._on_grid(self._env.grid.free, spec)).astype(np.float32)

    def scene_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._env.scene.bounds

    def goal_footprint(self, spec: GridSpec) -> np.ndarray:
        """(rows, cols) bool: the Instance-ImageNav goal object's true footprint on a grid ``spec`` of the
        episode frame (all False for an ImageNav episode)."""
        if not hasattr(self._env, "goal_object_footprint"):
            return np.zeros(spec.shape, bool)
        return self._on_grid(self._env.goal_object_footprint(), spec)

    # the shortest-path oracle's view of the world
    def world_pose(self) -> Pose2D:
        return self._env.pose

    def navgrid(self):
        return self._env.grid

    def goal_distance(self) -> float:
        return float(self._env.goal_distance())

    def goal_field(self) -> np.ndarray:
        return self._env.goal_field()

    def motion(self):
        return self._env.motion
