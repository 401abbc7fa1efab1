"""A map-level exploration environment for the ANS global policy: no rendering, the same map and planner.

``MapExploreEnv`` (gymnasium id ``ans_debit/MapExplore-v0``) is Active Neural SLAM's global-policy MDP on a
scene's true occupancy (``NavGrid``), fast enough to train a policy on two CPU cores:

- **Sensor footprint.** What the depth projection (``mapping.projection``) would mark, cast on the true
  grid: the camera's field of view (``hfov_deg``) inside the projection's ``V x V`` patch (``V *
  resolution`` ahead, half that either side), occluded by the scene's obstacles (``n_rays`` rays, the first
  obstacle sample of each ray ends it). A visible obstacle cell is marked obstacle and explored; a visible
  floor cell explored when it lies at least ``floor_near_m`` ahead (the camera's lower image edge meets the
  floor there: height / tan(VFOV / 2), 1.25 m for the default camera). The footprint is an ``EgoMap``, so it
  is registered into a ``GlobalMap`` exactly as the navigator registers a mapper's patch.
- **Motion.** Between two decisions the project's FMM planner (``planning.fmm``, with its collision map)
  drives the agent towards the long-term goal for ``steps_per_goal`` steps (ANS: 25) under the run's
  actuation noise (``sim.motion``: LoCoBot by default); the agent's map is built at the *odometry* pose (the
  noisy sensor, as the navigator's ``--pose odometry``), planned on at that pose, and grows like the
  navigator's. Once the agent is within 0.5 m of the goal it turns in place for the rest of the 25 steps.
- **Observation** (ANS's): ``map``, ``(8, G, G)`` float32 in [0, 1]: obstacle, explored, current location,
  visited of a local window (``local_cells * local_res_m`` metres, max-pooled from the map's 5 cm cells)
  and of a global window (``global_res_m`` cells) both centred on the agent; ``heading``, (sin, cos) of the
  odometry yaw.
- **Action**: a point in [-1, 1]^2: the long-term goal at (row, col) offsets ``a * goal_range_m`` from the
  agent in the map (``goal_cell``; the learned policy of the navigator maps its output the same way).
- **Reward**: the newly explored area in m^2 (of the *true* map: the same footprint registered at the true
  pose on the scene's grid) times ``reward_scale``. ``info`` carries ``explored_m2`` (true, cumulative),
  ``coverage`` (explored free floor over the scene's free floor) and ``steps``.
- **Episodes** last ``max_steps`` low-level steps (``max_steps / steps_per_goal`` decisions). Scenes come
  from ``scenes`` (default: v1's train split), drawn by the episode's seed; a scene stays loaded for
  ``episodes_per_scene`` episodes (loading one takes seconds).

``drive`` is the low-level loop, shared with ``coverage_check`` (``ans_debit.training.policy``), which
replays the same goals in the full simulator with the depth projection of rendered frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from mapping.frames import GridSpec, Pose2D
from mapping.global_map import EXPLORED, VISITED, GlobalMap, MapConfig
from mapping.projection import EgoMap
from planning.fmm import FORWARD, LEFT, STOP, FMMPlanner, PlannerConfig
from planning.policy_obs import goal_cell, policy_observation, pooled_window  # noqa: F401 (re-exported)

from .motion import Actuation, MotionConfig, Odometry, OdometryConfig, step


@dataclass(frozen=True)
class ExploreEnvConfig:
    """The map-level exploration MDP (module docstring)."""

    scenes: tuple[str, ...] = ()
    """Scene specs to draw from (empty: v1's train split)."""
    episodes_per_scene: int = 4
    """Episodes on one scene before the next is drawn."""
    up: str = "y"
    """Up axis of mesh files among ``scenes``."""
    scale: float = 1.0
    """Metres per unit of mesh files among ``scenes``."""
    max_steps: int = 500
    """Low-level steps per episode."""
    steps_per_goal: int = 25
    """Low-level steps between two decisions (ANS: 25)."""
    vision_cells: int = 64
    """The projection's patch side V (cells of 5 cm)."""
    hfov_deg: float = 90.0
    """The camera's horizontal field of view."""
    floor_near_m: float = 1.25
    """Floor nearer than this ahead is below the image (camera height / tan(VFOV / 2))."""
    occluder_min_height_m: float = 1.0
    """Only obstacles reaching above this height (over the floor) block the view: the camera (1.25 m) sees
    the floor beyond a bed, a table or a low box. 0: every obstacle of the grid blocks it."""
    n_rays: int = 91
    """Rays cast across the field of view for occlusion."""
    local_cells: int = 64
    """Side G of both observation windows (cells)."""
    local_res_m: float = 0.10
    """Cell side of the local window (m)."""
    global_res_m: float = 0.40
    """Cell side of the global window (m)."""
    goal_range_m: float = 12.8
    """An action of +-1 puts the goal this far from the agent along each map axis (m)."""
    reward_scale: float = 0.1
    """Reward per m^2 newly explored."""
    replan_every: int = 5
    """The planner solves its distance field every this many steps (and after a collision or a new goal);
    between solves the agent follows the last field, checked against the current map (the navigator
    solves every step; this is the environment's one shortcut for speed, 1 turns it off)."""
    noise: OdometryConfig = field(default_factory=OdometryConfig)
    """Actuation and odometry noise (default: LoCoBot)."""
    motion: MotionConfig = field(default_factory=MotionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    map: MapConfig = field(default_factory=MapConfig)


class Footprint:
    """The sensor footprint of the depth projection, cast on a true occupancy grid (module docstring)."""

    def __init__(self, config: ExploreEnvConfig, resolution_m: float = 0.05):
        V, res = config.vision_cells, resolution_m
        self.V, self.res = V, res
        er, ec = np.mgrid[0:V, 0:V]
        fwd = (V - 1 - er + 0.5) * res
        right = (ec - V // 2 + 0.5) * res
        half = math.radians(config.hfov_deg) / 2
        bearing = np.arctan2(right, fwd)
        self.fwd, self.right = fwd.ravel(), right.ravel()
        self.range = np.hypot(fwd, right).ravel()
        self.in_fov = (np.abs(bearing) <= half).ravel()
        n = config.n_rays
        self.bin = np.clip(((bearing.ravel() + half) / (2 * half) * n).astype(int), 0, n - 1)
        self.floor_ok = self.fwd >= config.floor_near_m
        # ray samples every half cell out to the patch's far corner
        angles = -half + (np.arange(n) + 0.5) * (2 * half / n)
        dist = np.arange(0.5, V * 1.12 * 2 + 1) * (res / 2)
        self.ray_d = dist
        self.ray_fwd = (np.cos(angles)[:, None] * dist[None, :]).ravel()
        self.ray_right = (np.sin(angles)[:, None] * dist[None, :]).ravel()
        self.n_rays = n

    @staticmethod
    def to_world(pose: Pose2D, fwd: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Agent-frame (forward, right) metres to world (x, z) at ``pose`` (the inverse of the map's lookup)."""
        s, c = math.sin(pose.yaw), math.cos(pose.yaw)
        return pose.x - s * fwd + c * right, pose.z - c * fwd - s * right

    def _lookup(self, mask: np.ndarray, spec: GridSpec, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        r, c = spec.world_to_cell(x, z)
        ok = spec.in_bounds(r, c)
        out = np.zeros(len(x), bool)
        out[ok] = mask[r[ok], c[ok]]
        return out

    def __call__(
        self, obstacle: np.ndarray, floor: np.ndarray, spec: GridSpec, pose: Pose2D, occluder: np.ndarray | None = None
    ) -> EgoMap:
        """The patch seen from world ``pose`` on a grid with ``obstacle`` cells, ``floor`` cells (free floor)
        and ``occluder`` cells that block the view (default: the obstacles)."""
        x, z = self.to_world(pose, self.ray_fwd, self.ray_right)
        hit = self._lookup(obstacle if occluder is None else occluder, spec, x, z).reshape(self.n_rays, -1)
        first = np.where(hit.any(1), hit.argmax(1), hit.shape[1])
        reach = np.append(self.ray_d, np.inf)[first]  # distance of each ray's first obstacle sample
        cx, cz = self.to_world(pose, self.fwd, self.right)
        ob = self._lookup(obstacle, spec, cx, cz)
        fl = self._lookup(floor, spec, cx, cz)
        visible = self.in_fov & (self.range <= reach[self.bin] + 0.75 * self.res)
        obst = visible & ob
        expl = obst | (visible & fl & self.floor_ok)
        V = self.V
        return EgoMap(obst.reshape(V, V).astype(np.float32), expl.reshape(V, V).astype(np.float32))


def occluders(scene, grid, min_height_m: float) -> np.ndarray:
    """Obstacle cells of ``grid`` whose surfaces reach above ``min_height_m`` over the floor (0: all of them)."""
    if min_height_m <= 0:
        return grid.obstacle
    from .navgrid import _band_points

    V = scene.vertices[scene.triangles].astype(np.float64)
    fy = grid.floor_y
    P = _band_points(V, fy + min_height_m, fy + grid.config.agent_height_m, grid.spec.resolution_m / 2)
    tall = np.zeros(grid.spec.shape, bool)
    if len(P):
        r, c = grid.spec.world_to_cell(P[:, 0], P[:, 2])
        ok = grid.spec.in_bounds(r, c)
        tall[r[ok], c[ok]] = True
    return tall & grid.obstacle


class Driver:
    """One episode's agent state on a scene: the true pose, the odometry belief, the agent's map (episode
    frame, at the belief), the true map (world frame, at the true pose) and the FMM planner. ``sense(pose)``
    gives the patch seen from a true world pose (the footprint here; rendered depth in the coverage check)."""

    def __init__(self, grid, start: Pose2D, config: ExploreEnvConfig, rng: np.random.Generator, sense):
        self.grid, self.config, self.sense = grid, config, sense
        self.start = self.pose = start
        self.actuation = Actuation(config.noise, config.motion, rng)
        self.odometry = Odometry(config.noise, rng)
        self.belief = self.odometry.reset()
        self.map = GlobalMap.centred(config.map)
        self.truth = GlobalMap(grid.spec, MapConfig(fusion="max"))
        self.planner = FMMPlanner(
            config.planner, self.map.spec.shape, self.map.spec.resolution_m, config.motion.turn_angle_deg
        )
        self.free = grid.free
        self.free_m2 = float(self.free.sum()) * grid.spec.resolution_m**2
        self.steps = 0
        self.collisions = 0
        self.trajectory: list[Pose2D] = [start]
        """The true world poses, the start's first."""
        self.goal: tuple[int, int] | None = None
        self._field, self._age, self._bumped = None, 0, False
        self._observe()

    # ------------------------------------------------------------------ state
    def cell(self) -> tuple[float, float]:
        s = self.map.spec
        return ((self.belief.z - s.origin_z) / s.resolution_m, (self.belief.x - s.origin_x) / s.resolution_m)

    def explored_m2(self) -> float:
        return float((self.truth.data[EXPLORED] > 0.5).sum()) * self.grid.spec.resolution_m**2

    def coverage(self) -> float:
        seen = (self.truth.data[EXPLORED] > 0.5) & self.free
        return float(seen.sum()) * self.grid.spec.resolution_m**2 / max(self.free_m2, 1e-9)

    def _observe(self) -> None:
        top, left = self.map.grow_to_hold(self.belief, self.config.map)
        if self.map.spec.shape != self.planner.shape:
            self.planner.grow(top, left, self.map.spec.shape)
            self._field = None
            if self.goal is not None:
                self.goal = (self.goal[0] + top, self.goal[1] + left)
        ego = self.sense(self.pose)
        self.map.register(ego, self.belief)
        self.map.mark_agent(self.belief)
        self.truth.register(ego, self.pose)

    # ------------------------------------------------------------------ motion
    def set_goal(self, cell: tuple[int, int]) -> None:
        self.goal = (int(cell[0]), int(cell[1]))
        self._field = None

    def step(self) -> int:
        """One low-level step towards the goal (turning in place once within 0.5 m of it); the action taken."""
        cell = self.cell()
        res = self.map.spec.resolution_m
        if self.goal is None or math.hypot(self.goal[0] - cell[0], self.goal[1] - cell[1]) * res < 0.5:
            action = LEFT
        else:
            action = self._plan(cell)
        before_true, before_belief = self.pose, self.belief
        res_step = step(self.grid, self.pose, action, self.config.motion, self.actuation.sample(action))
        self.pose = res_step.pose
        self.belief = self.odometry.update(before_true, self.pose, action)
        self.collisions += int(res_step.collided)
        self.trajectory.append(self.pose)
        moved = math.hypot(self.belief.x - before_belief.x, self.belief.z - before_belief.z)
        self._bumped = self.planner.note_motion(cell, before_belief.yaw, action, moved) is not None
        self.steps += 1
        self._observe()
        return action

    def _plan(self, cell: tuple[float, float]) -> int:
        """The planner's action: a fresh solve every ``replan_every`` steps, after a collision or a new goal;
        in between the last field's descent, with the short-term goal's line checked on the current map."""
        p, cfg = self.planner, self.config
        r, c = int(cell[0]), int(cell[1])
        fresh = self._field is None or self._age >= cfg.replan_every or self._bumped
        if not fresh:
            win, field = self._field
            r0, r1, c0, c1 = win
            fresh = not (r0 <= r < r1 and c0 <= c < c1) or not math.isfinite(field[r - r0, c - c0])
        if fresh:
            out = p.plan(self.map.blocked, cell, self.belief.yaw, np.array([self.goal]), self.map.data[VISITED])
            self._field = (out.window, out.field) if out.reachable else None
            self._age = 1
            action = out.action
        else:
            win, field = self._field
            r0, r1, c0, c1 = win
            vis = self.map.data[VISITED]
            trav = p.traversible(
                self.map.blocked[r0:r1, c0:c1], vis[r0:r1, c0:c1], (r - r0, c - c0), p.collision[r0:r1, c0:c1]
            )
            action, _ = p._step(field, trav, win, cell, self.belief.yaw)
            self._age += 1
        return FORWARD if action == STOP else int(action)

    def drive(self, cell: tuple[int, int], steps: int) -> None:
        self.set_goal(cell)
        for _ in range(steps):
            self.step()


def start_pose(grid, rng: np.random.Generator) -> Pose2D:
    """A random navigable start with a random heading (world frame)."""
    x, z = grid.sample_navigable(rng, 1)[0]
    return Pose2D(float(x), float(z), float(rng.uniform(-math.pi, math.pi)))


class MapExploreEnv(gym.Env):
    """ANS's global-policy MDP on a true occupancy grid (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, config: ExploreEnvConfig | None = None, **overrides):
        self.config = config = ExploreEnvConfig(**overrides) if config is None else config
        if config.max_steps % config.steps_per_goal:
            raise ValueError(
                f"max_steps {config.max_steps} is not a multiple of steps_per_goal {config.steps_per_goal}"
            )
        G = config.local_cells
        self.observation_space = gym.spaces.Dict(
            {
                "map": gym.spaces.Box(0.0, 1.0, (8, G, G), np.float32),
                "heading": gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.footprint = Footprint(config)
        self._scene_key, self._grid, self._left = None, None, 0
        self.driver: Driver | None = None

    def _scene_ids(self) -> list[str]:
        if self.config.scenes:
            return list(self.config.scenes)
        from .scenes import split_scene_ids

        return split_scene_ids("train")

    def _load(self, spec: str):
        from .scenes import load_scene

        scene = load_scene(spec, up=self.config.up, scale=self.config.scale)
        grid = scene.navgrid
        self._scene_key, self._grid = spec, grid
        self._occluder = occluders(scene, grid, self.config.occluder_min_height_m)
        return grid

    def sense(self, pose: Pose2D) -> EgoMap:
        g = self._grid
        return self.footprint(g.obstacle, g.free, g.spec, pose, self._occluder)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        options = options or {}
        if "scene" in options:
            spec = str(options["scene"])
            if spec != self._scene_key:
                self._load(spec)
            self._left = 0
        elif self._grid is None or self._left <= 0:
            ids = self._scene_ids()
            self._load(ids[int(rng.integers(len(ids)))])
            self._left = self.config.episodes_per_scene
        self._left -= 1
        start = start_pose(self._grid, rng)
        self.driver = Driver(self._grid, start, self.config, rng, self.sense)
        return self._obs(), self._info()

    def _obs(self) -> dict:
        c = self.config
        return policy_observation(self.driver.map, self.driver.belief, c.local_cells, c.local_res_m, c.global_res_m)

    def _info(self) -> dict:
        d = self.driver
        return {
            "scene": self._scene_key,
            "steps": d.steps,
            "explored_m2": d.explored_m2(),
            "coverage": d.coverage(),
            "collisions": d.collisions,
            "goal": d.goal,
        }

    def goal_of(self, action) -> tuple[int, int]:
        d = self.driver
        cell = d.cell()
        return goal_cell(action, (int(cell[0]), int(cell[1])), d.map.spec, self.config.goal_range_m)

    def step(self, action):
        if self.driver is None:
            raise RuntimeError("call reset() before step()")
        d = self.driver
        before = d.explored_m2()
        d.drive(self.goal_of(action), self.config.steps_per_goal)
        reward = (d.explored_m2() - before) * self.config.reward_scale
        terminated = False
        truncated = d.steps >= self.config.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info()
