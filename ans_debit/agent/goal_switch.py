"""The navigator's goal decisions as one state machine (``GoalSwitch``): when exploration turns into seeking
the goal, when a seek is given up, the look before STOP, approach and refine, and STOP itself. ``ANSAgent``
(``ans_debit.agent.navigator``) owns the map, the planner and the sensors; each step it hands the switch the
pose and the detector's (t, R, v) (``switch`` or ``evidence``, then ``approach_check`` for an object) and, in
seek, asks it for the action (``seek``: None hands the step back to exploration).

States (``mode``, with the look's and the approach's sub-states) and transitions:

- EXPLORE: no goal estimate; the exploration policy moves the agent. -> SEEK on the first sighting with
  v > T whose place was not rejected (``first``), or once the goal belief's peak reaches ``evidence_level``
  x T (``evidence``).
- SEEK: the target is the fused estimate; the planner moves the agent towards it. -> LOOK when the target is
  reached (``confirm_stop``) or STOP without the look; -> EXPLORE, the estimate dropped, when it stays
  unreachable for ``unreachable_steps`` plans or goes stale (``stale_steps`` without support within
  ``stale_radius_m``), or (``evidence``) when the peak decays below ``evidence_release`` x its level.
- LOOK (SEEK with ``confirm`` set): the agent turns to the goal's believed heading and judges its views.
  -> STOP on a confirming view; -> APPROACH when that view places the goal beyond ``stop_distance_m``
  (``confirm_approach``); -> SEEK on a view that sees the goal farther on (refine, at most
  ``confirm_max_refines`` in a row); -> EXPLORE when nothing confirms (the place is rejected).
- APPROACH (SEEK with ``approaching`` > 0): the walk to a confirmed estimate. -> STOP when reached,
  unreachable or after ``APPROACH_MAX_STEPS``.
- STOP: final.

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

Look before STOP (``agent.switch.confirm_stop``, either rule). Arrived at the target, the agent turns to face
the goal camera's believed heading (the v-weighted mean of the sightings' goal orientations near the target)
and STOPs once a view facing it (``confirm_facing``: within ``confirm_facing_deg``, by default half a turn;
else any view of the look) gives v > T with the goal within ``confirm_distance_m`` (or, facing it, if the best
such view gave ``confirm_ratio * T``: by default the oracle's 0.6, a detector's 1, which leaves only the
first; with ``confirm_approach`` a confirmed goal placed beyond ``stop_distance_m`` is walked to first). A
view that sees the goal (v > T) but farther away refines the target: the agent seeks that view's estimate and
looks again there (at most ``confirm_max_refines`` times in a row: most wrong STOPs are a metre or two off,
not at the wrong place). With ``confirm_votes`` N > 0 the look also STOPs once N of its views (any heading)
placed the goal within ``confirm_distance_m`` with v >= ``release_ratio`` x T: a detector out of its training
world often sees a goal it stands at just under T, view after view. Otherwise the place is rejected (no
estimate within ``reject_radius_m`` of it counts again) and exploration resumes.
"""

from __future__ import annotations

import math
from enum import Enum

import cv2
import numpy as np

from mapping.frames import Pose2D, agent_to_frame
from perception.types import RPEV
from planning.fmm import LEFT, RIGHT, STOP, disk

from .belief import GoalBelief
from .goal_object import ObjectSighting, footprint_point, sighting_from_rpev

APPROACH_MAX_STEPS = 20  # confirm_approach: the most steps of the walk to a confirmed estimate before STOP


class Mode(str, Enum):
    """The navigator's mode (a str, so it compares equal to and serialises as its value)."""

    EXPLORE = "explore"
    SEEK = "seek"
    STOP = "stop"


def goal_point_from_t(pose: Pose2D, t: np.ndarray) -> tuple[float, float]:
    """Episode-frame (x, z) of a camera-frame point t seen by the agent at ``pose`` (camera level)."""
    return agent_to_frame(pose, float(t[2]), float(t[0]))


class GoalSwitch:
    """The goal decisions of one episode (module docstring). ``agent`` is the navigator whose map, planner,
    config and threshold comparisons (``_over``) it reads; the state below is the switch's own."""

    def __init__(self, agent):
        self.agent = agent
        self.mode = Mode.EXPLORE
        self.switch_step: int | None = None
        self.fused: np.ndarray | None = None
        self.fused_w = 0.0
        self.since_support = 0
        self.unreachable = 0
        self.probe_plans = 0  # plans of this episode that probed, not counted as unreachable (probe_max_steps)
        self.probed = 0  # plans of this episode that approached a target the map cut off (approach_max_steps)
        self.nearest_m = math.inf  # the nearest the agent came (straight line) to the current seek's target
        self.belief = GoalBelief(agent.map.spec)
        self.sightings: list[tuple[float, float, float, float, float]] = []  # x, z, heading dx, dz, v
        self.confirm: dict | None = None
        self.rejections = 0
        self.rejected_steps: list[int] = []  # the step of each of belief.rejected_points (reject_for_steps)
        self.refines = 0  # refinements in a row of the look before STOP (reset by a rejection)
        self.approaching = 0  # confirmed: steps walked so far to the confirming view's estimate (confirm_approach)
        self.object_sightings: list[tuple[ObjectSighting, float]] = []  # fused into the object estimate, weights
        self.object_confirmed = False  # a close sighting agreed with the target (instance.confirm_range_m)
        self._footprint: tuple | None = None  # (spec, mask): the oracle's true goal footprint on the map

    def _sighting(self, pose: Pose2D, rpev: RPEV) -> np.ndarray:
        """The estimate's episode-frame point, recorded with the goal camera's heading (from R: the goal
        camera's forward axis seen from the agent) for the look before STOP."""
        est = np.array(goal_point_from_t(pose, rpev.t))
        d = np.asarray(rpev.R, float) @ np.array([0.0, 0.0, 1.0])  # goal forward, in the agent's camera
        hx, hz = agent_to_frame(pose, float(d[2]), float(d[0]))
        self.sightings.append((float(est[0]), float(est[1]), hx - pose.x, hz - pose.z, float(rpev.v)))
        return est

    def rejected_hiding(self) -> list[bool]:
        """For each of ``belief.rejected_points``: whether it still hides its sightings. Under the ``first``
        rule a place hides them for ``reject_for_steps`` steps after its rejection (0: for good); the evidence
        rule's belief forgets a rejected place for good."""
        cfg = self.agent.config.switch
        k = cfg.reject_for_steps if cfg.rule == "first" else 0
        return [not k or self.agent.step_i - at < k for at in self.rejected_steps]

    def _rejected(self, xz) -> bool:
        r = self.agent.config.switch.reject_radius_m
        return any(
            hiding and math.hypot(xz[0] - x, xz[1] - z) <= r
            for (x, z), hiding in zip(self.belief.rejected_points, self.rejected_hiding())
        )

    def evidence(self, pose: Pose2D, rpev: RPEV, seen: np.ndarray) -> None:
        """The evidence rule (``ans_debit.agent.belief``): update the goal belief, switch on its peak."""
        cfg = self.agent.config.switch
        T = cfg.threshold
        rng = math.hypot(float(rpev.t[0]), float(rpev.t[2]))
        sigma = cfg.evidence_sigma_m + cfg.evidence_sigma_per_m * rng
        sighted = rpev.v > T
        est = self._sighting(pose, rpev) if sighted else None
        if sighted and self.agent.object_mode:  # the belief holds the object, not the goal camera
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
            self.mode, self.fused, self.fused_w, self.nearest_m = Mode.SEEK, np.array(xz), peak, math.inf
            if self.switch_step is None:
                self.switch_step = self.agent.step_i
        elif self.mode == Mode.SEEK:
            if xz is None or peak < cfg.evidence_release * level:
                self.mode, self.fused, self.fused_w = Mode.EXPLORE, None, 0.0
            else:
                self.fused, self.fused_w = np.array(xz), peak

    def switch(self, pose: Pose2D, rpev: RPEV) -> None:
        """Fuse an estimate with v above the (hysteresis) threshold; latch into seek mode."""
        cfg = self.agent.config.switch
        if self.confirm is not None or not self.agent._over(
            rpev.v, None if self.mode == Mode.EXPLORE else "release_ratio"
        ):
            self.since_support += 1
            return
        sg = self._object_sighting(pose, rpev) if self.agent.object_mode else None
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
            self.mode, self.nearest_m = Mode.SEEK, math.inf
            if self.switch_step is None:
                self.switch_step = self.agent.step_i

    def goal_cells(self, xz) -> np.ndarray:
        """Cells (N, 2) of a disk of ``goal_radius_cells`` around an episode-frame point. Instance-ImageNav:
        the object point's disk of ``instance.goal_radius_m``, or (oracle) the true footprint, each grown
        past the planner's obstacle dilation so that free space touches it."""
        if self.agent.object_mode == "gt":
            m = cv2.dilate(self._true_footprint().astype(np.uint8), disk(self.agent.planner.dilation + 2))
            return np.argwhere(m > 0)
        r, c = self.agent.map.spec.world_to_cell(float(xz[0]), float(xz[1]))
        k = self.agent.config.planner.goal_radius_cells
        if self.agent.object_mode:
            k = int(round(self.agent.config.instance.goal_radius_m / self.agent.map.spec.resolution_m))
            k = max(k, self.agent.planner.dilation + 2)
        return np.argwhere(disk(k) > 0) + [r - k, c - k]

    def _object_sighting(self, pose: Pose2D, rpev: RPEV) -> ObjectSighting:
        ins = self.agent.config.instance
        obj = rpev.object_t if ins.object == "keypoints" else None
        return sighting_from_rpev(
            pose, rpev.t, rpev.R, self.agent.camera.height_m, self.agent.goal_camera_height_m, ins.max_range_m, obj
        )

    def _object_point(self, sg: ObjectSighting) -> tuple[float, float]:
        """The object point of one sighting: measured (``keypoints``), on the current map (``axis``, and
        ``keypoints`` without a measurement), or the true footprint's point nearest to the goal camera
        (``gt``)."""
        if self.agent.object_mode == "gt":
            p = footprint_point(self._true_footprint(), self.agent.map.spec, (sg.x, sg.z))
            return p if p is not None else (sg.x, sg.z)
        if sg.point is not None:  # measured by the detector (keypoints)
            return sg.point
        x, z, _ = sg.on_map(self.agent.map.obstacle, self.agent.map.spec)
        return x, z

    def _true_footprint(self) -> np.ndarray:
        if self._footprint is None or self._footprint[0] != self.agent.map.spec:
            self._footprint = (self.agent.map.spec, self.agent.privileged.goal_footprint(self.agent.map.spec))
        return self._footprint[1]

    def approach_check(self, pose: Pose2D, rpev: RPEV) -> None:
        """While seeking an object: a sighting from within ``confirm_range_m`` of it that places the object
        at the target confirms the target (the look before STOP then passes on arrival)."""
        if self.fused is None or not self.agent._over(rpev.v):
            return
        x, z = self._object_point(self._object_sighting(pose, rpev))
        near = math.hypot(x - pose.x, z - pose.z) <= self.agent.config.instance.confirm_range_m
        if near and math.hypot(x - self.fused[0], z - self.fused[1]) <= self.agent.config.switch.reject_radius_m:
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
        r = max(self.agent.config.switch.reject_radius_m, 1.0)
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
        if self.agent.object_mode:
            x, z = self._object_point(self._object_sighting(pose, r))
            return math.hypot(x - pose.x, z - pose.z)
        return math.hypot(float(r.t[0]), float(r.t[2]))

    def _look_before_stop(self, pose: Pose2D) -> int | None:
        """Turn to face the goal's believed heading; STOP as soon as a view gives v > T with the goal within
        ``confirm_distance_m``, or once facing it if the best such view on the way gave v >= ``confirm_ratio``
        * T (standing a little off the goal camera's spot, the truth itself is often below T); otherwise
        reject the place (``reject_radius_m``) and go back to exploring (None). With ``confirm_facing`` only
        the views facing the heading (within ``confirm_facing_deg``, by default half a turn) confirm; the views on
        the way may still refine."""
        cfg = self.agent.config.switch
        c = self.confirm
        r = self.agent.look_rpev()  # the verifier's view where one is configured (agent.debit.verify_checkpoint)
        turn = None  # the turn that faces the goal's believed heading, None once facing it (or given up)
        facing = True  # within confirm_facing_deg of that heading (or no heading known, or the turns spent)
        if c["yaw"] is not None and c["turns"] < cfg.confirm_max_turns:
            err = (c["yaw"] - pose.yaw + math.pi) % (2 * math.pi) - math.pi
            half = self.agent.config.turn_angle_deg / 2
            if abs(math.degrees(err)) > half:
                turn = LEFT if err > 0 else RIGHT
            tol = half if cfg.confirm_facing_deg is None else max(half, cfg.confirm_facing_deg)
            facing = abs(math.degrees(err)) <= tol
        judged = facing or not cfg.confirm_facing  # a view that may confirm
        dist = self._view_distance(pose, r) if r is not None and judged else math.inf
        near = dist <= cfg.confirm_distance_m
        if near and self.agent._over(r.v):
            if cfg.confirm_approach and not self.agent.object_mode and dist > cfg.stop_distance_m:
                return self._approach(pose, r)
            self.mode = Mode.STOP
            return STOP
        if r is not None and self.refines < cfg.confirm_max_refines and self.agent._over(r.v):
            return self._refine(pose, r)
        if cfg.confirm_votes and r is not None and self._vote(pose, r):
            self.mode = Mode.STOP
            return STOP
        if near:
            c["best"] = max(c.get("best", 0.0), float(r.v))
        if turn is not None:
            c["turns"] += 1
            return turn
        if self.agent._over(c.get("best", 0.0), "confirm_ratio", strict=False):
            self.mode = Mode.STOP
            return STOP
        self.belief.reject(float(c["target"][0]), float(c["target"][1]), cfg.reject_radius_m)
        self.rejected_steps.append(self.agent.step_i)
        self.rejections += 1
        self.refines = 0
        self.confirm, self.mode, self.fused, self.fused_w = None, Mode.EXPLORE, None, 0.0
        self.object_sightings, self.object_confirmed = [], False
        return None

    def _vote(self, pose: Pose2D, r: RPEV) -> bool:
        """``confirm_votes``: count this view of the look (any heading) if it places the goal within
        ``confirm_distance_m`` with v >= ``release_ratio`` x T; True once ``confirm_votes`` views have."""
        cfg = self.agent.config.switch
        if self._view_distance(pose, r) <= cfg.confirm_distance_m and self.agent._over(r.v, "release_ratio", False):
            self.confirm["votes"] = self.confirm.get("votes", 0) + 1
        return self.confirm.get("votes", 0) >= cfg.confirm_votes

    def _approach(self, pose: Pose2D, rpev: RPEV) -> int | None:
        """Confirmed, the goal placed farther than ``stop_distance_m``: walk to this view's estimate and STOP
        there without another look (``confirm_approach``; at once where the planner finds no way to it, or
        after ``APPROACH_MAX_STEPS``). Later sightings go on refining the estimate on the way."""
        self.confirm, self.approaching, self.mode = None, 1, Mode.SEEK
        self.fused, self.fused_w = np.array(goal_point_from_t(pose, rpev.t)), max(float(rpev.v), 1e-3)
        return self.seek(pose, self.agent._cell(pose))

    def _refine(self, pose: Pose2D, rpev: RPEV) -> int | None:
        """The look saw the goal, farther than the confirm distance: seek this view's estimate instead (the
        belief forgets the place it stood on: the goal is not there, the detector says, but near)."""
        c, cfg = self.confirm, self.agent.config.switch
        est = goal_point_from_t(pose, rpev.t)
        if self.agent.object_mode:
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
        return self.seek(pose, self.agent._cell(pose))

    def seek(self, pose: Pose2D, cell) -> int | None:
        cfg = self.agent.config.switch
        if self.confirm is not None:
            return self._look_before_stop(pose)
        if self.agent.object_mode and cfg.rule == "first":  # (the evidence rule's belief moves by itself)
            self._refresh_object()
        out = self.agent._plan(cell, pose.yaw, self.goal_cells(self.fused))
        self.agent.last_plan = out
        dist_m = out.distance_cells * self.agent.map.spec.resolution_m
        straight = math.hypot(pose.x - self.fused[0], pose.z - self.fused[1])
        # reached: by the planner's distance, or (goal inside mapped obstacles) by the straight-line one
        reached = dist_m < cfg.stop_distance_m or straight < (0.5 if out.reachable else 1.0) * cfg.stop_distance_m
        if cfg.reach_nearest_m is not None and out.nearest and straight <= cfg.reach_nearest_m:
            reached = True  # as near as the map lets it come, and near enough for the look to judge
        if self.approaching:  # (a bounded walk: a confirmed goal is not given up)
            if reached or not out.reachable or self.approaching > APPROACH_MAX_STEPS:
                self.mode = Mode.STOP
                return STOP
            self.approaching += 1
        if reached:
            if cfg.confirm_stop and self.agent.object_mode != "gt" and not self.object_confirmed:
                # (the oracle's footprint needs no second look; a close sighting of the object was one)
                yaw = self._goal_heading() if not self.agent.object_mode else self._bearing(pose, self.fused)
                self.confirm = {"target": self.fused.copy(), "yaw": yaw, "turns": 0}
                return self._look_before_stop(pose)
            self.mode = Mode.STOP
            return STOP
        if out.reachable:
            self.unreachable = 0
        elif out.probing and self.probe_plans < cfg.probe_max_steps:  # walking into what closes the way
            self.probe_plans += 1
        elif self.probed < cfg.approach_max_steps and (out.probing or straight < self.nearest_m - 0.05):
            self.probed += 1  # an approach to what cuts the target off that gets on: not given up on
        else:
            self.unreachable += 1
        self.nearest_m = min(self.nearest_m, straight)
        stale = self.since_support >= cfg.stale_steps and straight < cfg.stale_radius_m
        if self.unreachable >= cfg.unreachable_steps or stale:
            if cfg.rule == "evidence":  # the belief forgets the place, or its peak would switch straight back
                self.belief.clear(float(self.fused[0]), float(self.fused[1]), cfg.reject_radius_m)
            self.mode, self.fused, self.fused_w, self.unreachable = Mode.EXPLORE, None, 0.0, 0
            self.object_sightings, self.object_confirmed = [], False
            return None
        return out.action
