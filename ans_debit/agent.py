"""The ANS + DEBiT navigator: mapper, pose source, perception, frontier global policy, FMM planner,
and the visibility switch that turns exploration into goal seeking.

One step (``ANSAgent.act``):

1. pose from odometry (``pose="odometry"``, the observation) or ground truth (``pose="gt"``), both in
   the episode frame;
2. egocentric patch from depth (``mapper="depth"``), registered into the global map; ``mapper="gt"``
   replaces the obstacle channel by the scene's true map (explored still comes from what was seen);
3. perception gives (t, R, v) (``perception="oracle"``: the simulator's labels, optionally noisy);
4. the switch (below) decides between explore and seek;
5. explore: the frontier policy picks a long-term goal every ``global_every_steps`` steps (or when the
   goal was reached or became unreachable); when no frontier is left, the agent revisits the explored
   place farthest from its trajectory and turns a full circle there (image goals are views, so having
   mapped a place is not the same as having looked at it from everywhere); seek: the target is the
   fused goal estimate;
6. the FMM planner gives the action; in seek mode the agent calls STOP once the planner's distance to the
   fused goal is below ``stop_distance_m``.

The switch (the agent's rule, not the planner's). An estimate is the goal camera's position ``pose (+)
t``: t's forward (z) and right (x) components turned into an episode-frame point. Estimates with
``v > T`` are fused by a v-weighted running mean; once fused weight exists, an estimate farther than
``gate_m`` from the fused point counts with a tenth of its weight, so one bad prediction cannot send the
agent off. The agent switches to seek the first time ``v > T`` and then latches: it keeps fusing
estimates with ``v > release_ratio * T`` (hysteresis) and stays in seek mode. It falls back to
exploration (dropping the estimate) when the estimate is unreachable on the map for ``unreachable_steps``
consecutive plans, or stale: no supporting estimate for ``stale_steps`` steps while the agent already
stands within ``stale_radius_m`` of the fused point without having stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from mapping.frames import Pose2D
from mapping.global_map import GlobalMap, MapConfig, map_size_for
from mapping.projection import MapperConfig, project_depth
from perception.types import RPEV
from planning.fmm import FORWARD, STOP, FMMPlanner, PlannerConfig, disk
from planning.frontier import FrontierConfig, FrontierPolicy

from .sim.motion import to_episode_frame

MAPPERS = ("depth", "gt")
POSES = ("odometry", "gt")
PERCEPTIONS = ("oracle",)


@dataclass(frozen=True)
class SwitchConfig:
    """The explore -> seek switch."""

    threshold: float = 0.5
    """T: the first estimate with v > T switches to seek."""
    release_ratio: float = 0.8
    """Hysteresis: in seek mode estimates with v > release_ratio * T keep being fused."""
    gate_m: float = 1.5
    """Estimates farther than this from the fused goal count with 0.1 of their weight (metres)."""
    stop_distance_m: float = 0.35
    """STOP when the planner's distance to the fused goal is below this (metres)."""
    unreachable_steps: int = 20
    """Fall back to exploring after this many consecutive plans with the goal unreachable."""
    stale_steps: int = 60
    """...or after this many steps without a supporting estimate..."""
    stale_radius_m: float = 1.0
    """...while standing within this of the fused goal (metres)."""


@dataclass(frozen=True)
class AgentConfig:
    """The navigator; nested component configs, each component receives only its own."""

    mapper: str = "depth"
    """Mapper: depth (project the depth sensor) or gt (the scene's true obstacle map)."""
    pose: str = "odometry"
    """Pose source: odometry (noisy sensor) or gt."""
    perception: str = "oracle"
    """Goal detector: oracle (simulator labels)."""
    perception_noise: float = 0.0
    """Oracle noise level: t gets N(0, (0.1 m * level * (1 + |t|/2))^2) per axis, v gets N(0, (0.1 * level)^2)."""
    global_every_steps: int = 25
    """Long-term goal period (steps)."""
    initial_spin: bool = True
    """Turn a full circle at the start (turns cost no path length) to map the surroundings and look for
    the goal before choosing where to go."""
    camera_hfov_deg: float = 90.0
    camera_height_m: float = 1.25
    switch: SwitchConfig = field(default_factory=SwitchConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    projection: MapperConfig = field(default_factory=MapperConfig)
    map: MapConfig = field(default_factory=MapConfig)


class OraclePerception:
    """(t, R, v) from the simulator's labels (``info_labels``), with optional noise."""

    def __init__(self, noise: float, rng: np.random.Generator):
        self.noise, self.rng = noise, rng

    def __call__(self, obs: dict, info: dict) -> RPEV:
        t = np.asarray(info["goal_relative_pose"]["t"], float).copy()
        R = np.asarray(info["goal_relative_pose"]["R"], float)
        v = float(info["visibility"])
        if self.noise > 0:
            t += self.rng.normal(0.0, 0.1 * self.noise * (1 + np.linalg.norm(t) / 2), 3)
            v = float(v + self.rng.normal(0.0, 0.1 * self.noise))
        return RPEV(t, R, v)


def goal_point_from_t(pose: Pose2D, t: np.ndarray) -> tuple[float, float]:
    """Episode-frame (x, z) of a camera-frame point t seen by the agent at ``pose`` (camera level)."""
    fwd, right = float(t[2]), float(t[0])
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    return pose.x - s * fwd + c * right, pose.z - c * fwd - s * right


class ANSAgent:
    def __init__(self, config: AgentConfig = AgentConfig()):
        for name, val, ok in (
            ("mapper", config.mapper, MAPPERS),
            ("pose", config.pose, POSES),
            ("perception", config.perception, PERCEPTIONS),
        ):
            if val not in ok:
                raise ValueError(f"unknown {name} '{val}'; choose one of {', '.join(ok)}")
        if not 0.0 <= config.switch.threshold <= 1.0:
            raise ValueError(f"threshold {config.switch.threshold} is outside [0, 1]")
        self.config = config

    # ----------------------------------------------------------------------------------- episode
    def reset(self, env, seed: int) -> None:
        """Start an episode in ``env`` (after ``env.reset``): sizes the map to the scene, builds the GT
        map for ``mapper="gt"``."""
        cfg = self.config
        self.env = env
        self.start = env.start_pose
        lo, hi = env.scene.bounds
        corners = [(x, z) for x in (lo[0], hi[0]) for z in (lo[2], hi[2])]
        extent = max(math.hypot(x - self.start.x, z - self.start.z) for x, z in corners)
        self.map = GlobalMap.centred(cfg.map, map_size_for(extent, cfg.map.size_m))
        self.planner = FMMPlanner(cfg.planner, self.map.spec.shape, self.map.spec.resolution_m)
        self.policy = FrontierPolicy(cfg.frontier)
        self.perception = OraclePerception(cfg.perception_noise, np.random.default_rng(seed))
        self.gt_obstacle = self._gt_map() if cfg.mapper == "gt" else None
        self.step_i = 0
        self.mode = "explore"
        self.switch_step: int | None = None
        self.fused: np.ndarray | None = None
        self.fused_w = 0.0
        self.since_support = 0
        self.unreachable = 0
        self.ltg: tuple[int, int] | None = None
        self.revisiting = False
        self.revisit_done: list[tuple[int, int]] = []
        self.spin_left = 0
        self.last_pose: Pose2D | None = None
        self.last_action: int | None = None
        self.last_plan = None
        self.last_rpev: RPEV | None = None
        self.trajectory: list[tuple[float, float]] = []

    def _gt_map(self) -> np.ndarray:
        """The scene's obstacle map (everything not free floor) resampled into the episode-frame map."""
        spec = self.map.spec
        grid = self.env.grid
        rows, cols = np.mgrid[0 : spec.rows, 0 : spec.cols]
        x, z = spec.cell_to_world(rows.ravel(), cols.ravel())
        s = self.start  # episode frame -> world, as motion.from_episode_frame
        c, si = math.cos(s.yaw), math.sin(s.yaw)
        wx = s.x + c * x + si * z
        wz = s.z - si * x + c * z
        r, cc = grid.spec.world_to_cell(wx, wz)
        ok = grid.spec.in_bounds(r, cc)
        free = np.zeros(len(wx), bool)
        free[ok] = grid.free[r[ok], cc[ok]]
        return (~free).reshape(spec.shape).astype(np.float32)

    # -------------------------------------------------------------------------------------- step
    def current_pose(self, obs: dict, info: dict) -> Pose2D:
        if self.config.pose == "gt":
            p = info["agent_pose"]
            return to_episode_frame(self.start, Pose2D(float(p[0]), float(p[1]), float(p[2])))
        p = obs["pose"]
        return Pose2D(float(p[0]), float(p[1]), float(p[2]))

    def _cell(self, pose: Pose2D) -> tuple[float, float]:
        s = self.map.spec
        return ((pose.z - s.origin_z) / s.resolution_m, (pose.x - s.origin_x) / s.resolution_m)

    def act(self, obs: dict, info: dict) -> int:
        cfg = self.config
        pose = self.current_pose(obs, info)
        cell = self._cell(pose)
        if self.last_pose is not None and self.last_action is not None:
            moved = math.hypot(pose.x - self.last_pose.x, pose.z - self.last_pose.z)
            self.planner.note_motion(self._cell(self.last_pose), self.last_pose.yaw, self.last_action, moved)
        # map
        ego = project_depth(
            info["depth"],
            cfg.camera_hfov_deg,
            cfg.camera_height_m,
            cfg.projection,
            math.radians(float(info.get("pitch_deg", 0.0))),
        )
        self.map.register(ego, pose, cfg.projection.resolution_m)
        self.map.mark_agent(pose)
        if self.gt_obstacle is not None:
            self.map.data[0] = self.gt_obstacle
        self.trajectory.append((pose.x, pose.z))
        # perception and the switch
        rpev = self.perception(obs, info)
        self.last_rpev = rpev
        T = cfg.switch.threshold
        accept = rpev.v > (T if self.mode == "explore" else cfg.switch.release_ratio * T)
        if accept:
            est = np.array(goal_point_from_t(pose, rpev.t))
            w = max(rpev.v, 1e-3)
            if self.fused is not None and np.linalg.norm(est - self.fused) > cfg.switch.gate_m:
                w *= 0.1
            self.fused = est if self.fused is None else (self.fused * self.fused_w + est * w) / (self.fused_w + w)
            self.fused_w += w
            self.since_support = 0
            if self.mode == "explore":
                self.mode = "seek"
                if self.switch_step is None:
                    self.switch_step = self.step_i
        else:
            self.since_support += 1
        action = self._seek(pose, cell) if self.mode == "seek" else None
        spin = int(round(360.0 / self.env.motion.turn_angle_deg))
        if action is None and cfg.initial_spin and self.step_i < spin:
            action = 2
        if action is None:
            action = self._explore(pose, cell)
        self.last_pose, self.last_action = pose, action
        self.step_i += 1
        return int(action)

    def _goal_cells(self, xz) -> np.ndarray:
        """Cells (N, 2) of a disk of ``goal_radius_cells`` around an episode-frame point."""
        r, c = self.map.spec.world_to_cell(float(xz[0]), float(xz[1]))
        k = self.config.planner.goal_radius_cells
        return np.argwhere(disk(k) > 0) + [r - k, c - k]

    def _seek(self, pose: Pose2D, cell) -> int | None:
        cfg = self.config.switch
        out = self.planner.plan(self.map.obstacle, cell, pose.yaw, self._goal_cells(self.fused), self.map.data[3])
        self.last_plan = out
        dist_m = out.distance_cells * self.map.spec.resolution_m
        straight = math.hypot(pose.x - self.fused[0], pose.z - self.fused[1])
        # reached: by the planner's distance, or (goal inside mapped obstacles) by the straight-line one
        if dist_m < cfg.stop_distance_m or straight < (0.5 if out.reachable else 1.0) * cfg.stop_distance_m:
            self.mode = "stop"
            return STOP
        self.unreachable = 0 if out.reachable else self.unreachable + 1
        stale = self.since_support >= cfg.stale_steps and straight < cfg.stale_radius_m
        if self.unreachable >= cfg.unreachable_steps or stale:
            self.mode, self.fused, self.fused_w, self.unreachable = "explore", None, 0.0, 0
            return None
        return out.action

    def _revisit_goal(self, rc) -> tuple[int, int] | None:
        """Once no frontier is left: the explored free cell farthest from every visited cell (and from earlier
        revisit points), at least 1.5 m away; the agent goes there and turns a full circle."""
        res = self.map.spec.resolution_m
        free = (self.map.explored > 0.5) & ~(cv2.dilate((self.map.obstacle > 0.5).astype(np.uint8), disk(4)) > 0)
        seen = (self.map.data[3] > 0.5).astype(np.uint8)
        for r, c in self.revisit_done:
            seen[r, c] = 1
        d = cv2.distanceTransform((1 - seen).astype(np.uint8), cv2.DIST_L2, 5)
        d[~free] = 0
        k = int(np.argmax(d))
        if d.flat[k] * res < 1.5:
            return None
        return divmod(k, d.shape[1])

    def _explore(self, pose: Pose2D, cell) -> int:
        cfg = self.config
        rc = (int(cell[0]), int(cell[1]))
        res = self.map.spec.resolution_m
        if self.ltg is not None and math.hypot(self.ltg[0] - cell[0], self.ltg[1] - cell[1]) * res < 0.5:
            if self.revisiting:  # arrived at a revisit point: look around
                self.spin_left = int(round(360.0 / self.env.motion.turn_angle_deg))
                self.revisit_done.append(self.ltg)
            else:
                self.policy.forget_goal(failed=True)
            self.ltg = None
        if (self.ltg is None or self.step_i % cfg.global_every_steps == 0) and not self.revisiting:
            self.ltg = self.policy(self.map.obstacle, self.map.explored, rc)
        elif self.revisiting and self.step_i % cfg.global_every_steps == 0 and self.spin_left == 0:
            fresh = self.policy(self.map.obstacle, self.map.explored, rc)  # new frontiers take precedence
            if fresh is not None:
                self.ltg, self.revisiting = fresh, False
        if self.spin_left > 0:
            self.spin_left -= 1
            return 2
        if self.ltg is None:  # no frontier left: revisit the explored place farthest from the trajectory
            self.ltg = self._revisit_goal(rc)
            self.revisiting = self.ltg is not None
        if self.ltg is None:
            self.last_plan = None
            return 2
        out = self.planner.plan(self.map.obstacle, cell, pose.yaw, np.array([self.ltg]), self.map.data[3])
        self.last_plan = out
        if not out.reachable:
            if self.revisiting:
                self.revisit_done.append(self.ltg)
                self.ltg = self._revisit_goal(rc)
            else:
                self.policy.forget_goal(failed=True)
                self.ltg = self.policy(self.map.obstacle, self.map.explored, rc)
            return 2
        return out.action if out.action != STOP else FORWARD
