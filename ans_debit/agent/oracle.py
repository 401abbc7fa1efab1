"""A scripted shortest-path agent (privileged, an oracle by name: it reads the true pose and the geodesic
field through the privileged handle, ``ans_debit.sim.privileged``).

It follows the steepest descent of the goal's geodesic field: it aims at the farthest point of the
descent path, up to ``lookahead_m`` ahead, that it can reach in a straight line, turns towards it when
the heading error exceeds half a turn step, else moves forward, and calls STOP once the geodesic
distance is below ``stop_distance_m``. When aligned but blocked it keeps turning one way until a forward
step gets it closer (and stops after a full circle without one). It is the reference the navigator is
compared to, and the embedded default of ``ans-debit run`` until the navigator lands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mapping.frames import wrap_angle

from ..sim.motion import Action, step


@dataclass(frozen=True)
class ShortestPathConfig:
    lookahead_m: float = 0.75
    """How far along the geodesic path to aim (metres)."""
    stop_distance_m: float = 0.5
    """Call STOP below this geodesic distance to the goal (metres)."""


class ShortestPathAgent:
    sensors = ("rgb", "imagegoal", "pose")

    def __init__(self, config: ShortestPathConfig = ShortestPathConfig()):
        self.config = config
        self._turn_dir = 0  # set while working around an obstacle: keep turning this way
        self._turns = 0  # turns made in that mode

    def reset(self, seed: int = 0, privileged=None) -> None:
        """Start an episode; ``privileged`` is the handle (``ans_debit.sim.privileged.EnvPrivileged``)."""
        if privileged is None:
            raise ValueError("the shortest-path agent is an oracle: it needs the privileged handle")
        self.privileged = privileged
        self._turn_dir = 0
        self._turns = 0

    def act(self, obs: dict | None = None) -> int:
        """The next action (the observation is not used: the oracle reads the world)."""
        h = self.privileged
        grid, pose, motion = h.navgrid(), h.world_pose(), h.motion()
        field = h.goal_field()
        dist = h.goal_distance()
        if dist < self.config.stop_distance_m:
            return int(Action.STOP)
        path = grid.descend(field, pose.x, pose.z, max_steps=int(self.config.lookahead_m / grid.spec.resolution_m) + 2)
        if len(path) < 2:
            return int(Action.STOP)
        target = path[1]
        for p in path[1:]:
            if math.hypot(p[0] - pose.x, p[1] - pose.z) > self.config.lookahead_m:
                break
            if grid.segment_free(pose.x, pose.z, p[0], p[1]):
                target = p
        want = math.atan2(-(target[0] - pose.x), -(target[1] - pose.z))
        err = float(wrap_angle(want - pose.yaw))
        half = math.radians(motion.turn_angle_deg) / 2
        nxt = step(grid, pose, Action.MOVE_FORWARD, motion)
        gain = dist - grid.sample_field(field, nxt.pose.x, nxt.pose.z)
        forward_ok = gain > 0.02
        if self._turn_dir:
            if forward_ok:
                self._turn_dir = 0
                return int(Action.MOVE_FORWARD)
            self._turns += 1
            if self._turns * motion.turn_angle_deg > 360:  # a full circle and no way closer: stop here
                return int(Action.STOP)
            return int(Action.TURN_LEFT if self._turn_dir > 0 else Action.TURN_RIGHT)
        if err > half:
            return int(Action.TURN_LEFT)
        if err < -half:
            return int(Action.TURN_RIGHT)
        if forward_ok:
            return int(Action.MOVE_FORWARD)
        self._turn_dir = 1 if err >= 0 else -1  # aligned but blocked: work around the corner
        self._turns = 0
        return int(Action.TURN_LEFT if self._turn_dir > 0 else Action.TURN_RIGHT)
