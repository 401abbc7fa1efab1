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

The evidence rule (``agent.switch.rule=evidence``; the rule above is ``first``, the paper's). Every step
updates a goal belief on the map (``ans_debit.agent.belief``): a sighting (v > T) adds v times a Gaussian where
it places the goal, and the cells the agent sees this step lose evidence unless v is near T. The agent
seeks the belief's peak once it reaches ``evidence_level * T``, follows the peak as it moves, and explores
again when it falls below ``evidence_release`` times that level.

Look before STOP (``agent.switch.confirm_stop``, either rule). Arrived at the target, the agent turns to
face the goal camera's believed heading (the v-weighted mean of the sightings' goal orientations near the
target) and STOPs once a view facing it (``confirm_facing``; else any view of the look) gives v > T with the
goal within ``confirm_distance_m`` (or, facing it, if the best such view gave ``confirm_ratio * T``: by default
the oracle's 0.6, a detector's 1, which leaves only the first; with ``confirm_approach`` a confirmed goal
placed beyond ``stop_distance_m`` is walked to first). A view that sees the goal (v > T) but farther away
refines the target: the agent seeks that view's estimate and looks again there (at most
``confirm_max_refines`` times in a row: most wrong STOPs are a metre or two off, not at the wrong place).
Otherwise the place is rejected (no estimate within ``reject_radius_m`` of it counts again) and exploration
resumes.
"""

from __future__ import annotations

import math
from enum import Enum

import cv2
import numpy as np

from mapping.frames import Pose2D, agent_to_frame, camera_rotation
from mapping.global_map import GlobalMap
from perception.types import RPEV
from planning.fmm import FORWARD, LEFT, LOOK_DOWN, LOOK_UP, RIGHT, STOP, FMMPlanner, disk

from ..sim.camera import CameraConfig
from .belief import GoalBelief
from .components import AgentConfig, BuildContext, build, check_name, sensors_of, with_confirm_ratio
from .goal_object import ObjectSighting, footprint_point, sighting_from_rpev

APPROACH_MAX_STEPS = 20  # confirm_approach: the most steps of the walk to a confirmed estimate before STOP


class Mode(str, Enum):
    """The navigator's mode (a str, so it compares equal to and serialises as its value)."""

    EXPLORE = "explore"
    SEEK = "seek"
    STOP = "stop"


def level_rpev(rpev: RPEV, pitch: float) -> RPEV:
    """A prediction made by a camera pitched by ``pitch`` (radians, > 0 up), in the level camera's frame."""
    L = camera_rotation(0.0, 0.0).T @ camera_rotation(0.0, pitch)  # pitched-camera vectors to level-camera ones
    obj = None if rpev.object_t is None else L @ np.asarray(rpev.object_t, float)
    return RPEV(L @ np.asarray(rpev.t, float), L @ np.asarray(rpev.R, float), rpev.v, obj)


def threshold_rhs(switch, factor: str | None = None) -> float:
    """What ``ANSAgent._over`` compares with: T, or T times the switch setting ``factor``."""
    return switch.threshold if factor is None else switch.threshold * getattr(switch, factor)


def goal_point_from_t(pose: Pose2D, t: np.ndarray) -> tuple[float, float]:
    """Episode-frame (x, z) of a camera-frame point t seen by the agent at ``pose`` (camera level)."""
    return agent_to_frame(pose, float(t[2]), float(t[0]))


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
        self.mode = Mode.EXPLORE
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
        self.last_ego = None
        self.bumps_forgotten = 0
        """Times the bumped cells were forgotten because they alone closed every way (``_plan``)."""
        self.trajectory: list[tuple[float, float]] = []
        self._goal_started = False
        self.prefetched = None
        self.belief = GoalBelief(self.map.spec)
        self.sightings: list[tuple[float, float, float, float, float]] = []  # x, z, heading dx, dz, v
        self.confirm: dict | None = None
        self.rejections = 0
        self.refines = 0  # refinements in a row of the look before STOP (reset by a rejection)
        self.approaching = 0  # confirmed: steps walked so far to the confirming view's estimate (confirm_approach)
        self.object_sightings: list[tuple[ObjectSighting, float]] = []  # fused into the object estimate, weights
        self.object_confirmed = False  # a close sighting agreed with the target (instance.confirm_range_m)
        self.pitch_deg = 0.0  # the agent's belief of its camera tilt (LOOK_UP / LOOK_DOWN)
        self.glance_left = -1  # turns of the looking-down circle left; decided on the first observation
        self.goal_camera_height_m: float | None = None
        self._footprint: tuple | None = None  # (spec, mask): the oracle's true goal footprint on the map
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
        if self.last_pose is not None and self.last_action is not None:
            moved = math.hypot(pose.x - self.last_pose.x, pose.z - self.last_pose.z)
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
        if cfg.switch.rule == "evidence":
            # a tilted view registers nothing, so it sees no cell
            seen = (
                np.zeros(self.map.spec.shape, bool)
                if tilted
                else self.map.seen(self.last_ego, pose, self.mapper.resolution_m)
            )
            self._evidence(pose, rpev, seen)
        else:
            self._switch(pose, rpev)
        if self.object_mode and self.mode == Mode.SEEK and self.confirm is None:
            self._approach_check(pose, rpev)
        action = self._glance() if tilted else None
        if action is None:
            action = self._seek(pose, cell) if self.mode == Mode.SEEK else None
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

    def _glance(self) -> int:
        """Tilted: go on turning the circle while exploring, else (done, or the goal seen) look up again."""
        if self.glance_left > 0 and self.mode == Mode.EXPLORE:
            self.glance_left -= 1
            return LEFT
        self.glance_left = 0
        return LOOK_UP

    def _sighting(self, pose: Pose2D, rpev: RPEV) -> np.ndarray:
        """The estimate's episode-frame point, recorded with the goal camera's heading (from R: the goal
        camera's forward axis seen from the agent) for the look before STOP."""
        est = np.array(goal_point_from_t(pose, rpev.t))
        d = np.asarray(rpev.R, float) @ np.array([0.0, 0.0, 1.0])  # goal forward, in the agent's camera
        hx, hz = agent_to_frame(pose, float(d[2]), float(d[0]))
        self.sightings.append((float(est[0]), float(est[1]), hx - pose.x, hz - pose.z, float(rpev.v)))
        return est

    def _rejected(self, xz) -> bool:
        r = self.config.switch.reject_radius_m
        return any(math.hypot(xz[0] - x, xz[1] - z) <= r for x, z in self.belief.rejected_points)

    def _evidence(self, pose: Pose2D, rpev: RPEV, seen: np.ndarray) -> None:
        """The evidence rule (``ans_debit.agent.belief``): update the goal belief, switch on its peak."""
        cfg = self.config.switch
        T = cfg.threshold
        rng = math.hypot(float(rpev.t[0]), float(rpev.t[2]))
        sigma = cfg.evidence_sigma_m + cfg.evidence_sigma_per_m * rng
        sighted = rpev.v > T
        est = self._sighting(pose, rpev) if sighted else None
        if sighted and self.object_mode:  # the belief holds the object, not the goal camera
            est = np.array(self._object_point(self._object_sighting(pose, rpev)))
        factor = 1.0 - cfg.evidence_miss * (1.0 - min(rpev.v / T, 1.0)) if T > 0 else 1.0
        keep = (float(est[0]), float(est[1]), 2.0 * sigma) if sighted else None
        self.belief.look(seen, factor, keep)
        if sighted:
            self.belief.add(float(est[0]), float(est[1]), max(float(rpev.v), 1e-3), sigma)
            self.since_support = 0
        else:
            self.since_support += 1
        if self.confirm is not None or self.approaching:
            return  # judging a place (the look before STOP decides), or walking to a confirmed one
        peak, xz = self.belief.peak()
        level = cfg.evidence_level * max(T, 1e-3)
        if self.mode == Mode.EXPLORE and xz is not None and peak >= level:
            self.mode, self.fused, self.fused_w = Mode.SEEK, np.array(xz), peak
            if self.switch_step is None:
                self.switch_step = self.step_i
        elif self.mode == Mode.SEEK:
            if xz is None or peak < cfg.evidence_release * level:
                self.mode, self.fused, self.fused_w = Mode.EXPLORE, None, 0.0
            else:
                self.fused, self.fused_w = np.array(xz), peak

    def _switch(self, pose: Pose2D, rpev: RPEV) -> None:
        """Fuse an estimate with v above the (hysteresis) threshold; latch into seek mode."""
        cfg = self.config.switch
        if self.confirm is not None or not self._over(rpev.v, None if self.mode == Mode.EXPLORE else "release_ratio"):
            self.since_support += 1
            return
        sg = self._object_sighting(pose, rpev) if self.object_mode else None
        obj = self._object_point(sg) if sg is not None else None
        if self._rejected(obj if obj is not None else goal_point_from_t(pose, rpev.t)):
            self.since_support += 1
            return
        est = self._sighting(pose, rpev)
        if obj is not None:
            est = np.array(obj)
        w = max(rpev.v, 1e-3)
        if self.fused is not None and np.linalg.norm(est - self.fused) > cfg.gate_m:
            w *= 0.1
        if sg is not None:
            self.object_sightings.append((sg, w))
        self.fused = est if self.fused is None else (self.fused * self.fused_w + est * w) / (self.fused_w + w)
        self.fused_w += w
        self.since_support = 0
        if self.mode == Mode.EXPLORE:
            self.mode = Mode.SEEK
            if self.switch_step is None:
                self.switch_step = self.step_i

    def _goal_cells(self, xz) -> np.ndarray:
        """Cells (N, 2) of a disk of ``goal_radius_cells`` around an episode-frame point. Instance-ImageNav:
        the object point's disk of ``instance.goal_radius_m``, or (oracle) the true footprint, each grown
        past the planner's obstacle dilation so that free space touches it."""
        if self.object_mode == "gt":
            m = cv2.dilate(self._true_footprint().astype(np.uint8), disk(self.planner.dilation + 2))
            return np.argwhere(m > 0)
        r, c = self.map.spec.world_to_cell(float(xz[0]), float(xz[1]))
        k = self.config.planner.goal_radius_cells
        if self.object_mode:
            k = int(round(self.config.instance.goal_radius_m / self.map.spec.resolution_m))
            k = max(k, self.planner.dilation + 2)
        return np.argwhere(disk(k) > 0) + [r - k, c - k]

    # ---------------------------------------------------------------- Instance-ImageNav: the object
    def _object_sighting(self, pose: Pose2D, rpev: RPEV) -> ObjectSighting:
        ins = self.config.instance
        obj = rpev.object_t if ins.object == "keypoints" else None
        return sighting_from_rpev(
            pose, rpev.t, rpev.R, self.camera.height_m, self.goal_camera_height_m, ins.max_range_m, obj
        )

    def _object_point(self, sg: ObjectSighting) -> tuple[float, float]:
        """The object point of one sighting: measured (``keypoints``), on the current map (``axis``, and
        ``keypoints`` without a measurement), or the true footprint's point nearest to the goal camera
        (``gt``)."""
        if self.object_mode == "gt":
            p = footprint_point(self._true_footprint(), self.map.spec, (sg.x, sg.z))
            return p if p is not None else (sg.x, sg.z)
        if sg.point is not None:  # measured by the detector (keypoints)
            return sg.point
        x, z, _ = sg.on_map(self.map.obstacle, self.map.spec)
        return x, z

    def _true_footprint(self) -> np.ndarray:
        if self._footprint is None or self._footprint[0] != self.map.spec:
            self._footprint = (self.map.spec, self.privileged.goal_footprint(self.map.spec))
        return self._footprint[1]

    def _approach_check(self, pose: Pose2D, rpev: RPEV) -> None:
        """While seeking an object: a sighting from within ``confirm_range_m`` of it that places the object
        at the target confirms the target (the look before STOP then passes on arrival)."""
        if self.fused is None or not self._over(rpev.v):
            return
        x, z = self._object_point(self._object_sighting(pose, rpev))
        near = math.hypot(x - pose.x, z - pose.z) <= self.config.instance.confirm_range_m
        if near and math.hypot(x - self.fused[0], z - self.fused[1]) <= self.config.switch.reject_radius_m:
            self.object_confirmed = True

    def _refresh_object(self) -> None:
        """Re-cast the fused sightings on the map as it is now (it fills in as the agent explores)."""
        if not self.object_sightings or self.fused is None:
            return
        pts = np.array([self._object_point(sg) for sg, _ in self.object_sightings])
        w = np.array([w for _, w in self.object_sightings])
        self.fused = (pts * w[:, None]).sum(0) / w.sum()

    def _goal_heading(self) -> float | None:
        """The goal camera's believed yaw: the v-weighted mean heading of the sightings near the target."""
        r = max(self.config.switch.reject_radius_m, 1.0)
        hx = hz = 0.0
        for x, z, dx, dz, v in self.sightings:
            if math.hypot(x - self.fused[0], z - self.fused[1]) <= r:
                n = math.hypot(dx, dz) or 1.0
                hx, hz = hx + v * dx / n, hz + v * dz / n
        if hx == 0.0 and hz == 0.0:
            return None
        return math.atan2(-hx, -hz)  # forward is (-sin yaw, -cos yaw)

    @staticmethod
    def _bearing(pose: Pose2D, xz) -> float:
        """The yaw that faces an episode-frame point from ``pose`` (forward is (-sin yaw, -cos yaw))."""
        return math.atan2(-(float(xz[0]) - pose.x), -(float(xz[1]) - pose.z))

    def _view_distance(self, pose: Pose2D, r: RPEV) -> float:
        """How far this view places the goal: the goal camera (ImageNav), the object (Instance-ImageNav)."""
        if self.object_mode:
            x, z = self._object_point(self._object_sighting(pose, r))
            return math.hypot(x - pose.x, z - pose.z)
        return math.hypot(float(r.t[0]), float(r.t[2]))

    def _look_before_stop(self, pose: Pose2D) -> int | None:
        """Turn to face the goal's believed heading; STOP as soon as a view gives v > T with the goal within
        ``confirm_distance_m``, or once facing it if the best such view on the way gave v >= ``confirm_ratio``
        * T (standing a little off the goal camera's spot, the truth itself is often below T); otherwise
        reject the place (``reject_radius_m``) and go back to exploring (None). With ``confirm_facing`` only
        the views facing the heading (within half a turn) confirm; the views on the way may still refine."""
        cfg = self.config.switch
        c = self.confirm
        r = self.last_rpev
        turn = None  # the turn that faces the goal's believed heading, None once facing it (or given up)
        if c["yaw"] is not None and c["turns"] < cfg.confirm_max_turns:
            err = (c["yaw"] - pose.yaw + math.pi) % (2 * math.pi) - math.pi
            if abs(math.degrees(err)) > self.config.turn_angle_deg / 2:
                turn = LEFT if err > 0 else RIGHT
        judged = turn is None or not cfg.confirm_facing  # a view that may confirm
        dist = self._view_distance(pose, r) if r is not None and judged else math.inf
        near = dist <= cfg.confirm_distance_m
        if near and self._over(r.v):
            if cfg.confirm_approach and not self.object_mode and dist > cfg.stop_distance_m:
                return self._approach(pose, r)
            self.mode = Mode.STOP
            return STOP
        if r is not None and self.refines < cfg.confirm_max_refines and self._over(r.v):
            return self._refine(pose, r)
        if near:
            c["best"] = max(c.get("best", 0.0), float(r.v))
        if turn is not None:
            c["turns"] += 1
            return turn
        if self._over(c.get("best", 0.0), "confirm_ratio", strict=False):
            self.mode = Mode.STOP
            return STOP
        self.belief.reject(float(c["target"][0]), float(c["target"][1]), cfg.reject_radius_m)
        self.rejections += 1
        self.refines = 0
        self.confirm, self.mode, self.fused, self.fused_w = None, Mode.EXPLORE, None, 0.0
        self.object_sightings, self.object_confirmed = [], False
        return None

    def _approach(self, pose: Pose2D, rpev: RPEV) -> int | None:
        """Confirmed, the goal placed farther than ``stop_distance_m``: walk to this view's estimate and STOP
        there without another look (``confirm_approach``; at once where the planner finds no way to it, or
        after ``APPROACH_MAX_STEPS``). Later sightings go on refining the estimate on the way."""
        self.confirm, self.approaching, self.mode = None, 1, Mode.SEEK
        self.fused, self.fused_w = np.array(goal_point_from_t(pose, rpev.t)), max(float(rpev.v), 1e-3)
        return self._seek(pose, self._cell(pose))

    def _refine(self, pose: Pose2D, rpev: RPEV) -> int | None:
        """The look saw the goal, farther than the confirm distance: seek this view's estimate instead (the
        belief forgets the place it stood on: the goal is not there, the detector says, but near)."""
        c, cfg = self.confirm, self.config.switch
        est = goal_point_from_t(pose, rpev.t)
        if self.object_mode:
            sg = self._object_sighting(pose, rpev)
            est = self._object_point(sg)
            self.object_sightings = [(sg, max(float(rpev.v), 1e-3))]
        self.refines += 1
        self.confirm = None
        if cfg.rule == "evidence":
            self.belief.clear(float(c["target"][0]), float(c["target"][1]), cfg.stop_distance_m * 2)
            self.belief.add(est[0], est[1], cfg.evidence_level * cfg.threshold, cfg.evidence_sigma_m)
        self.fused, self.fused_w, self.since_support = np.array(est), max(float(rpev.v), 1e-3), 0
        self.mode = Mode.SEEK
        return self._seek(pose, self._cell(pose))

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

    def _seek(self, pose: Pose2D, cell) -> int | None:
        cfg = self.config.switch
        if self.confirm is not None:
            return self._look_before_stop(pose)
        if self.object_mode and cfg.rule == "first":  # (the evidence rule's belief moves by itself)
            self._refresh_object()
        out = self._plan(cell, pose.yaw, self._goal_cells(self.fused))
        self.last_plan = out
        dist_m = out.distance_cells * self.map.spec.resolution_m
        straight = math.hypot(pose.x - self.fused[0], pose.z - self.fused[1])
        # reached: by the planner's distance, or (goal inside mapped obstacles) by the straight-line one
        reached = dist_m < cfg.stop_distance_m or straight < (0.5 if out.reachable else 1.0) * cfg.stop_distance_m
        if self.approaching:  # (a bounded walk: a confirmed goal is not given up)
            if reached or not out.reachable or self.approaching > APPROACH_MAX_STEPS:
                self.mode = Mode.STOP
                return STOP
            self.approaching += 1
        if reached:
            if cfg.confirm_stop and self.object_mode != "gt" and not self.object_confirmed:
                # (the oracle's footprint needs no second look; a close sighting of the object was one)
                yaw = self._goal_heading() if not self.object_mode else self._bearing(pose, self.fused)
                self.confirm = {"target": self.fused.copy(), "yaw": yaw, "turns": 0}
                return self._look_before_stop(pose)
            self.mode = Mode.STOP
            return STOP
        self.unreachable = 0 if out.reachable else self.unreachable + 1
        stale = self.since_support >= cfg.stale_steps and straight < cfg.stale_radius_m
        if self.unreachable >= cfg.unreachable_steps or stale:
            if cfg.rule == "evidence":  # the belief forgets the place, or its peak would switch straight back
                self.belief.clear(float(self.fused[0]), float(self.fused[1]), cfg.reject_radius_m)
            self.mode, self.fused, self.fused_w, self.unreachable = Mode.EXPLORE, None, 0.0, 0
            self.object_sightings, self.object_confirmed = [], False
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
                self.spin_left = self.full_turn_steps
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
