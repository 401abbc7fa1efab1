"""The ANS + DEBiT navigator: mapper, pose source, perception, frontier global policy, FMM planner,
and the visibility switch that turns exploration into goal seeking.

The agent contract (habitat-lab's): ``reset`` starts an episode, ``act(obs)`` returns an action, and
``obs`` carries only the agent's sensors (``sensors``: rgb, imagegoal, the odometry pose, and depth where
the configured mapper declares a depth sensor). The components come from ``ans_debit.agent.components``;
oracle components (named gt / oracle) get the privileged handle, the others see nothing but ``obs``.
The map starts at ``agent.map.size_m`` around the start pose and grows when the agent nears an edge.

One step (``ANSAgent.act``):

1. the mapper projects the observation into an egocentric patch (``learned``: predicted from RGB;
   ``depth``: the depth projection), and the pose component gives the pose, episode frame (``odometry``:
   the observation; ``corrected``: odometry refined by matching the patch against the map so far;
   ``gt``: the truth);
2. the mapper registers the patch into the global map at that pose (``gt``: the scene's true obstacles,
   explored still from what was seen);
3. perception gives (t, R, v) (``oracle``: the simulator's labels, optionally noisy; ``none``: v = 0);
   DEBiT beside the learned mapper runs in a second thread from the step's start, while 1-2 run
   (``agent.parallel_perception``; the result is the same);
4. the goal switch (``GoalSwitch``, below) decides between explore and seek;
5. explore: the global policy (``frontier``, or ``learned``: ANS's PPO policy, which reads the whole map
   and the pose belief) picks a long-term goal every ``global_every_steps`` steps (or when the
   goal was reached or became unreachable); when no frontier is left, the agent revisits the explored
   place farthest from its trajectory and turns a full circle there (image goals are views, so having
   mapped a place is not the same as having looked at it from everywhere); seek: the target is the
   fused goal estimate;
6. the FMM planner gives the action; in seek mode the agent calls STOP once the planner's distance to the
   fused goal is below ``stop_distance_m``.

Steps 4 and 6's decisions (the switch, the evidence rule, the look before STOP, approach and refine) are
``ans_debit.agent.goal_switch.GoalSwitch``, a state machine of their own; its docstring states the rules.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mapping.frames import Pose2D, camera_rotation
from mapping.global_map import GlobalMap
from perception.types import RPEV
from planning.fmm import FORWARD, LEFT, LOOK_DOWN, LOOK_UP, STOP, FMMPlanner, disk

from ..sim.camera import CameraConfig
from .components import BuildContext, build, check_name, sensors_of
from .config import AgentConfig, with_confirm_ratio
from .goal_switch import GoalSwitch, Mode


def level_rpev(rpev: RPEV, pitch: float) -> RPEV:
    """A prediction made by a camera pitched by ``pitch`` (radians, > 0 up), in the level camera's frame."""
    L = camera_rotation(0.0, 0.0).T @ camera_rotation(0.0, pitch)  # pitched-camera vectors to level-camera ones
    obj = None if rpev.object_t is None else L @ np.asarray(rpev.object_t, float)
    return RPEV(L @ np.asarray(rpev.t, float), L @ np.asarray(rpev.R, float), rpev.v, obj)


def threshold_rhs(switch, factor: str | None = None) -> float:
    """What ``ANSAgent._over`` compares with: T, or T times the switch setting ``factor``."""
    return switch.threshold if factor is None else switch.threshold * getattr(switch, factor)


class ANSAgent:
    """The navigator. ``reset(seed, privileged)`` starts an episode, ``act(obs)`` gives the next action;
    ``obs`` holds the keys in ``sensors`` and nothing else reaches the agent. ``privileged`` is the handle
    for oracle components (``ans_debit.sim.privileged``); it may be None when none is configured."""

    def __init__(
        self, config: AgentConfig = AgentConfig(), camera: CameraConfig = CameraConfig(), task: str = "imagenav"
    ):
        if task not in ("imagenav", "instance_imagenav"):
            raise ValueError(f"task '{task}' is not imagenav or instance_imagenav")
        for kind in ("mapper", "pose", "perception", "policy"):
            check_name(kind, getattr(config, kind))
        if not 0.0 <= config.switch.threshold <= 1.0:
            raise ValueError(f"threshold {config.switch.threshold} is outside [0, 1]")
        if not 0.0 < config.turn_angle_deg <= 180.0:
            raise ValueError(f"turn_angle_deg {config.turn_angle_deg} is outside (0, 180]")
        self.config = config = with_confirm_ratio(config)
        self.camera = camera
        self.task = task
        # Instance-ImageNav seeks the object (``ans_debit.agent.goal_object``); with object=camera it is ImageNav's
        # agent
        self.object_mode = config.instance.object if task == "instance_imagenav" else None
        if self.object_mode == "camera":
            self.object_mode = None
        self.sensors = sensors_of(config) + (("imagegoal_camera",) if task == "instance_imagenav" else ())
        self.prefetched: dict | None = None
        """This step's network outputs computed by a lockstep batch (``begin_goal`` first), used by ``act``."""
        self.threshold_tests: list | None = None
        """When a list, every comparison with T appends ``(x, factor, strict)`` to it (``_over``)."""

    # ----------------------------------------------------------------------------------- episode
    def reset(self, seed: int, privileged=None) -> None:
        """Start an episode: an empty map of the configured size around the start pose, fresh components."""
        cfg = self.config
        ctx = BuildContext(self.camera, cfg.map.resolution_m, np.random.default_rng(seed), privileged)
        if self.object_mode == "gt" and privileged is None:
            raise ValueError("agent.instance.object=gt is an oracle: it needs the privileged handle")
        self.privileged = privileged if self.object_mode == "gt" else None  # the object oracle's, nobody else's
        self.mapper = build("mapper", cfg, ctx)
        self.pose_source = build("pose", cfg, ctx)
        self.perception = build("perception", cfg, ctx)
        self.policy = build("policy", cfg, ctx)
        self.map = GlobalMap.centred(cfg.map)
        self.planner = FMMPlanner(cfg.planner, self.map.spec.shape, self.map.spec.resolution_m, cfg.turn_angle_deg)
        self.full_turn_steps = int(round(360.0 / cfg.turn_angle_deg))
        self.step_i = 0
        self.goal = GoalSwitch(self)
        self.ltg: tuple[int, int] | None = None
        self.revisiting = False
        self.revisit_done: list[tuple[int, int]] = []
        self.spin_left = 0
        self.walked_since_look = 0.0  # metres walked since the last full circle (``look_every_m``)
        self.start_xz: tuple[float, float] | None = None  # the first pose of the episode (``look_within_m``)
        self.last_pose: Pose2D | None = None
        self.last_action: int | None = None
        self.last_plan = None
        self.last_rpev: RPEV | None = None
        self.look_rpevs: dict[int, RPEV] = {}
        """The verifier's prediction (``agent.debit.verify_checkpoint``) at each step of this episode the look
        before STOP judged; empty without a verifier."""
        self._obs: dict | None = None
        self.last_ego = None
        self.bumps_forgotten = 0
        """Times the bumped cells were forgotten because they alone closed every way (``_plan``)."""
        self.trajectory: list[tuple[float, float]] = []
        self._goal_started = False
        self.prefetched = None
        self.pitch_deg = 0.0  # the agent's belief of its camera tilt (LOOK_UP / LOOK_DOWN)
        self.glance_left = -1  # turns of the looking-down circle left; decided on the first observation
        self.goal_camera_height_m: float | None = None
        self._parallel = bool(
            cfg.parallel_perception
            and getattr(self.perception, "parallel_safe", False)
            and getattr(self.mapper, "overlaps_perception", False)
        )
        if self._parallel and getattr(self, "_pool", None) is None:  # one thread for the agent's lifetime
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="perception")

    # -------------------------------------------------------------------------------------- step
    def _over(self, x: float, factor: str | None = None, strict: bool = True) -> bool:
        """``x > T`` (``strict``; else ``x >= T``), T times the switch setting ``factor`` where one is named.
        Under the ``first`` rule every use of T is one of these comparisons, so an exact forking sweep
        (``ans_debit.runs.forking``) can tell from ``threshold_tests`` which thresholds would have decided alike."""
        x = float(x)
        if self.threshold_tests is not None:
            self.threshold_tests.append((x, factor, strict))
        rhs = threshold_rhs(self.config.switch, factor)
        return x > rhs if strict else x >= rhs

    def _cell(self, pose: Pose2D) -> tuple[float, float]:
        s = self.map.spec
        return ((pose.z - s.origin_z) / s.resolution_m, (pose.x - s.origin_x) / s.resolution_m)

    def _grow(self, pose: Pose2D) -> None:
        """Keep the agent away from the map's edges; every cell index the agent holds follows the growth."""
        top, left = self.map.grow_to_hold(pose, self.config.map)
        if self.map.spec.shape == self.planner.shape:
            return
        self.planner.grow(top, left, self.map.spec.shape)
        self.belief.grow(top, left, self.map.spec)
        self.policy.shift(top, left)
        if self.ltg is not None:
            self.ltg = (self.ltg[0] + top, self.ltg[1] + left)
        self.revisit_done = [(r + top, c + left) for r, c in self.revisit_done]

    def begin_goal(self, obs: dict) -> None:
        """At the episode's first observation: hand the goal image to the detector (once per episode)."""
        if not self._goal_started:
            self.glance_left = 0
            if "imagegoal_camera" in obs:  # Instance-ImageNav: the goal image's own camera, to whom it may concern
                self.perception.reset(obs["imagegoal"], obs["imagegoal_camera"])
                self.goal_camera_height_m = float(obs["imagegoal_camera"][1])
                if self.object_mode and float(obs["imagegoal_camera"][2]) < self.config.instance.look_down_below_deg:
                    self.glance_left = self.full_turn_steps
            else:
                self.perception.reset(obs["imagegoal"])
            self._goal_started = True

    def act(self, obs: dict) -> int:
        cfg = self.config
        self.begin_goal(obs)
        # what a lockstep batch (ans_debit.runs.batching) computes for this observation: the detector's "rpev" (a
        # future), the mapper's "ego"; the same numbers this step would compute
        pre, self.prefetched = self.prefetched or {}, None
        # the detector reads only the observation: it may run while the mapper and the pose work
        pending = pre.get("rpev")  # a lockstep batch's row (its future)
        if pending is None and self._parallel:
            pending = self._pool.submit(self.perception, obs)
        pose = self.pose_source(obs)
        tilted = self.pitch_deg != 0.0  # looking down (Instance-ImageNav): the mappers read level views only
        ego = None if tilted else (pre["ego"] if "ego" in pre else self.mapper.project(obs))
        if tilted:
            if hasattr(self.pose_source, "hold"):  # no patch this step: the next one matches no previous patch
                self.pose_source.hold()
        elif hasattr(self.pose_source, "correct"):  # refine the pose by matching the patch against the map
            pose = self.pose_source.correct(pose, ego, self.map, self.mapper.resolution_m)
        self._grow(pose)
        cell = self._cell(pose)
        if self.start_xz is None:
            self.start_xz = (pose.x, pose.z)
        if self.last_pose is not None and self.last_action is not None:
            moved = math.hypot(pose.x - self.last_pose.x, pose.z - self.last_pose.z)
            if self.last_action == FORWARD:  # (a turn's actuation noise is no walk)
                self.walked_since_look += moved
            bump = self.planner.note_motion(self._cell(self.last_pose), self.last_pose.yaw, self.last_action, moved)
            if bump is not None:  # a wall the map missed: kept for good, and nothing is seen through it
                reach = 1.12 * self.config.projection.vision_range_cells * self.config.projection.resolution_m
                self.map.mark_bump(bump, pose, reach)
        # map
        if ego is not None:
            self.last_ego = self.mapper.register(self.map, ego, pose)
        self.map.mark_agent(pose)
        self.trajectory.append((pose.x, pose.z))
        # perception and the switch
        rpev = pending.result() if pending is not None else self.perception(obs)
        if tilted:  # the prediction in the level camera's frame, which every rule below reads
            rpev = level_rpev(rpev, math.radians(self.pitch_deg))
        self.last_rpev = rpev
        self._obs = obs
        if cfg.switch.rule == "evidence":
            # a tilted view registers nothing, so it sees no cell
            seen = (
                np.zeros(self.map.spec.shape, bool)
                if tilted
                else self.map.seen(self.last_ego, pose, self.mapper.resolution_m)
            )
            self.goal.evidence(pose, rpev, seen)
        else:
            self.goal.switch(pose, rpev)
        if self.object_mode and self.mode == Mode.SEEK and self.confirm is None:
            self.goal.approach_check(pose, rpev)
        action = self._glance() if tilted else None
        if action is None:
            action = self.goal.seek(pose, cell) if self.mode == Mode.SEEK else None
        if action is None and cfg.initial_spin and self.step_i < self.full_turn_steps:
            action = LEFT
        if action is None and self.glance_left > 0 and self.mode == Mode.EXPLORE:
            action = LOOK_DOWN  # a steep goal camera: a second circle, looking down
        if action is None:
            action = self._explore(pose, cell)
        if action in (LOOK_UP, LOOK_DOWN):
            self.pitch_deg += self.config.instance.look_step_deg * (1.0 if action == LOOK_UP else -1.0)
        self.last_pose, self.last_action = pose, action
        self.step_i += 1
        return int(action)

    def look_rpev(self) -> RPEV | None:
        """The prediction the look before STOP judges this step's view by: the verifier's
        (``agent.debit.verify_checkpoint``, computed once a step, only when asked) where one is configured (with
        ``verify_rule`` either: the one of the two with the higher v), else the detector's own (``last_rpev``)."""
        if getattr(self.perception, "verifier", None) is None or self._obs is None:
            return self.last_rpev
        if self.step_i not in self.look_rpevs:
            r = self.perception.verify(self._obs)
            if self.pitch_deg != 0.0:
                r = level_rpev(r, math.radians(self.pitch_deg))
            self.look_rpevs[self.step_i] = r
        r = self.look_rpevs[self.step_i]
        if self.config.debit.verify_rule == "either" and self.last_rpev is not None and self.last_rpev.v >= r.v:
            return self.last_rpev
        return r

    def _glance(self) -> int:
        """Tilted: go on turning the circle while exploring, else (done, or the goal seen) look up again."""
        if self.glance_left > 0 and self.mode == Mode.EXPLORE:
            self.glance_left -= 1
            return LEFT
        self.glance_left = 0
        return LOOK_UP

    # ---------------------------------------------------------------- Instance-ImageNav: the object

    def _plan(self, cell, yaw: float, goal_cells: np.ndarray):
        """The planner's step around the map's obstacles and bumped cells; when the bumped cells alone close
        every way (after the planner cleared its collision strips), they were misplaced: forgotten."""
        out = self.planner.plan(self.map.blocked, cell, yaw, goal_cells, self.map.data[3])
        if not out.reachable and self.map.bumped.any():
            again = self.planner.plan(self.map.obstacle, cell, yaw, goal_cells, self.map.data[3])
            if again.reachable:
                self.map.bumped[:] = False
                self.bumps_forgotten += 1
                return again
        return out

    def _revisit_goal(self, rc) -> tuple[int, int] | None:
        """Once no frontier is left: the explored free cell farthest from every visited cell (and from earlier
        revisit points), at least 1.5 m away; the agent goes there and turns a full circle. With
        ``revisit_again``, when none is left: the farthest from the earlier revisit points alone (a new round
        once those are used up too)."""
        out = self._revisit_from(rc, trajectory=True)
        if out is None and self.config.revisit_again:
            out = self._revisit_from(rc, trajectory=False)
            if out is None and self.revisit_done:
                self.revisit_done = self.revisit_done[-1:]  # a new round (not straight back to the last one)
                out = self._revisit_from(rc, trajectory=False)
        return out

    def _revisit_from(self, rc, trajectory: bool) -> tuple[int, int] | None:
        res = self.map.spec.resolution_m
        free = (self.map.explored > 0.5) & ~(cv2.dilate((self.map.obstacle > 0.5).astype(np.uint8), disk(4)) > 0)
        seen = (self.map.data[3] > 0.5).astype(np.uint8) if trajectory else np.zeros(free.shape, np.uint8)
        seen[rc[0], rc[1]] = 1  # (on the trajectory already; the one cell to keep away from without it)
        for r, c in self.revisit_done:
            seen[r, c] = 1
        d = cv2.distanceTransform((1 - seen).astype(np.uint8), cv2.DIST_L2, 5)
        d[~free] = 0
        k = int(np.argmax(d))
        if d.flat[k] * res < 1.5:
            return None
        return divmod(k, d.shape[1])

    def circle_gain_m2(self, cell, rays: int = 72) -> float:
        """Ground (m^2) a full circle here would see that the map has not: rays from ``cell`` to the
        projection's range over the agent's own map, each stopped by the first obstacle cell; every sample is
        weighted by the ring area it stands for (2 pi r / rays cells at radius r)."""
        m = self.map
        res = m.spec.resolution_m
        R = int(round(self.config.projection.vision_range_cells * self.config.projection.resolution_m / res))
        a = np.linspace(0.0, 2.0 * math.pi, rays, endpoint=False)
        r = np.arange(1, R + 1, dtype=float)
        rr = np.rint(cell[0] + np.sin(a)[:, None] * r[None]).astype(int)
        cc = np.rint(cell[1] + np.cos(a)[:, None] * r[None]).astype(int)
        inside = (rr >= 0) & (rr < m.spec.shape[0]) & (cc >= 0) & (cc < m.spec.shape[1])
        rr, cc = np.clip(rr, 0, m.spec.shape[0] - 1), np.clip(cc, 0, m.spec.shape[1] - 1)
        open_ = np.cumsum((m.obstacle[rr, cc] > 0.5) | ~inside, axis=1) == 0
        new = open_ & (m.explored[rr, cc] < 0.5)
        return float((new * (2.0 * math.pi * r / rays)[None]).sum() * res * res)

    def _explore(self, pose: Pose2D, cell) -> int:
        cfg = self.config
        rc = (int(cell[0]), int(cell[1]))
        res = self.map.spec.resolution_m
        if self.ltg is not None and math.hypot(self.ltg[0] - cell[0], self.ltg[1] - cell[1]) * res < 0.5:
            if self.revisiting:  # arrived at a revisit point: look around
                self.spin_left = self.full_turn_steps
                self.revisit_done.append(self.ltg)
            else:
                self.policy.forget_goal(failed=True)
            self.ltg = None
        observe = getattr(self.policy, "observe", None)  # a policy that reads the whole map (the learned one)
        if observe is not None:
            observe(self.map, pose)
        if (self.ltg is None or self.step_i % cfg.global_every_steps == 0) and not self.revisiting:
            self.ltg = self.policy(self.map.obstacle, self.map.explored, rc)
        elif self.revisiting and self.step_i % cfg.global_every_steps == 0 and self.spin_left == 0:
            fresh = self.policy(self.map.obstacle, self.map.explored, rc)  # new frontiers take precedence
            if fresh is not None:
                self.ltg, self.revisiting = fresh, False
        if (
            cfg.look_every_m is not None
            and self.spin_left == 0
            and self.walked_since_look >= cfg.look_every_m
            and (cfg.look_until_step is None or self.step_i < cfg.look_until_step)
            and (
                cfg.look_within_m is None
                or math.hypot(pose.x - self.start_xz[0], pose.z - self.start_xz[1]) <= cfg.look_within_m
            )
            and (cfg.look_min_new_m2 <= 0 or self.circle_gain_m2(cell) >= cfg.look_min_new_m2)
        ):
            self.spin_left = self.full_turn_steps  # look around: the views beside and behind the way walked
        if self.spin_left > 0:
            self.spin_left -= 1
            self.walked_since_look = 0.0
            return LEFT
        if self.ltg is None:  # no frontier left: revisit the explored place farthest from the trajectory
            self.ltg = self._revisit_goal(rc)
            self.revisiting = self.ltg is not None
        if self.ltg is None:
            self.last_plan = None
            return LEFT
        out = self._plan(cell, pose.yaw, np.array([self.ltg]))
        self.last_plan = out
        if not out.reachable:
            if self.revisiting:
                self.revisit_done.append(self.ltg)
                self.ltg = self._revisit_goal(rc)
            else:
                self.policy.forget_goal(failed=True)
                self.ltg = self.policy(self.map.obstacle, self.map.explored, rc)
            return LEFT
        return out.action if out.action != STOP else FORWARD


SWITCH_VIEW = (
    "mode",
    "switch_step",
    "fused",
    "fused_w",
    "since_support",
    "unreachable",
    "belief",
    "confirm",
    "rejections",
    "refines",
)
"""The goal switch's state that runs, recordings and tests read (and tests set) through the agent."""


def _switch_state(name: str) -> property:
    return property(lambda self: getattr(self.goal, name), lambda self, v: setattr(self.goal, name, v))


for _name in SWITCH_VIEW:
    setattr(ANSAgent, _name, _switch_state(_name))
