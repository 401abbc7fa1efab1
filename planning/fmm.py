"""The fast-marching local planner (ANS / SemExp style) on an obstacle map, with a collision map.

Per plan:

1. traversible = not (obstacles dilated by a disk of ``dilation`` cells) and not collision cells; the
   visited cells and a 3 x 3 block around the agent are forced free (the agent has been there);
   unexplored cells count as free (optimistic planning);
2. the goal cells (a disk of ``goal_radius_cells`` around a point, or any mask) are the zero set of
   ``skfmm.distance`` over the traversible cells (dx = 1 cell); unreachable cells get ``inf``;
3. short-term goal: the farthest point, within ``step_size_cells`` of the agent, of the field's
   steepest-descent path that the agent can reach in a straight traversible line (so no shortcut through
   a wall; the first path cell when none is);
4. action: TURN_LEFT / TURN_RIGHT if the relative angle to the short-term goal exceeds half a turn
   (0.55 of it, so an error of exactly half a turn cannot flip-flop), else MOVE_FORWARD.

Planning runs in a window around the agent and the goal (``window_margin_cells`` around both) instead
of the whole map when ``use_window`` is on; ``ans-debit bench planner`` measures both.

Replanning. A forward step that moved less than ``collision_threshold_m`` marks a strip of cells ahead
of the agent in the collision map (its width grows while the agent stays stuck). When the distance to the
goal has not improved for ``stuck_steps`` forward steps, the dilation shrinks by one cell (down to
``min_dilation_cells``, the body radius). When collision cells close every way to the goal, the
collision map is cleared.

Map conventions: ``mapping.frames`` (episode frame, rows along +Z, columns along +X); headings are yaw
(0 faces -Z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import skfmm

STOP, FORWARD, LEFT, RIGHT = 0, 1, 2, 3
LOOK_UP, LOOK_DOWN = 4, 5
"""Instance-ImageNav's camera tilt actions (habitat's ids; the planner never gives them)."""


@dataclass(frozen=True)
class PlannerConfig:
    """FMM planner settings (cells are map cells)."""

    step_size_cells: int = 10
    """Radius of the short-term goal window (cells)."""
    dilation_cells: int = 3
    """Obstacle dilation radius at the start of an episode (cells): agent radius plus a margin."""
    min_dilation_cells: int = 2
    """The dilation never shrinks below this (cells): the agent's body radius."""
    goal_radius_cells: int = 2
    """Point goals become disks of this radius (cells)."""
    collision_threshold_m: float = 0.20
    """A forward step that moved less than this is a collision (metres)."""
    collision_length_cells: int = 3
    """Length of the strip marked ahead of the agent on a collision (cells)."""
    stuck_steps: int = 10
    """Plans without progress before the dilation shrinks."""
    use_window: bool = True
    """Plan in a window around agent and goal rather than on the whole map."""
    window_margin_cells: int = 60
    """Margin of the planning window around agent and goal (cells)."""
    narrow_retry: bool = False
    """A goal unreachable at the current dilation is planned again at ``min_dilation_cells`` (the body
    radius) before it counts as unreachable: a doorway or a gap between furniture that the safety margin
    closes. The narrower dilation holds until the goal changes. Off by default: with oracle perception on the
    true map and pose it won 2 goals and lost none (v1 70,000-, 80,000-; val and Willow unchanged), but in the
    default pipeline, whose learned map shows gaps that are not there, it won 3 and lost 5 (val and v1
    70,000-, 56 each; docs/global-policy.md)."""
    approach_unreachable: bool = True
    """A goal the map cuts off: head for the reachable cell nearest to it (straight-line distance) instead of
    turning in place, so that the agent looks at what closes the way (a spurious obstacle of a learned map
    clears; a real one stays). The plan still says unreachable (``reachable`` False, distance inf). On by
    default since its out-of-distribution A/B (docs/generalization.md): 56 ood episodes, oracle perception
    49 -> 50 goals, the default pipeline 29 -> 29 (SPL 0.205 -> 0.217); the Willow floor plan with oracle
    perception 3 -> 4 of 8, the default pipeline 1 -> 0 (a wrong STOP); 28 val episodes, default pipeline,
    18 -> 20: out of distribution 5 episodes won and 3 lost, on val 2 goals more. Off, the
    agent turns in place, gives up after ``unreachable_steps`` plans and switches straight back at the next
    sighting: where the learned map cuts the goal off, it never leaves its start."""
    no_reverse_turn: bool = True
    """A turn that would undo the last one (LEFT after RIGHT, or RIGHT after LEFT) while the heading is within
    one turn of the short-term goal's bearing goes FORWARD instead: with actuation noise and a pose that
    jitters by a fraction of a cell, a bearing between two headings otherwise makes the agent turn back and
    forth in place for tens of steps (78 steps an episode, on average, in 16 traced failures of the default
    pipeline on v1 70,000-). On by default since 2026-12-24, with ``probe_cells``, ``keep_collisions_unreachable``
    and ``revisit_again`` (docs/generalization.md, "The seek loop, traced"). False: the turns as before."""
    probe_cells: int = 20
    """A goal the map cuts off, the agent already as near as the map lets it come (``approach_unreachable``
    finds no nearer cell): plan again with the mapped obstacles forgotten within this many cells of the agent,
    so that it walks into what closes the way. A real obstacle stops it and its collision cells (kept, as with
    ``keep_collisions_unreachable``) close that way; an obstacle the learned map saw where there is none is
    walked through. 20 (1 m) by default since 2026-12-24 (docs/generalization.md, "The seek loop, traced"). 0:
    turn in place until the seek gives up (``switch.unreachable_steps``)."""
    keep_collisions_unreachable: bool = True
    """A goal still unreachable with the collision cells forgotten is cut off by the map itself, not by them:
    keep them. False: every plan to such a goal forgets every collision, so an approach to the nearest
    reachable cell (``approach_unreachable``) bumps into the same unmapped obstacle step after step. On by default
    since 2026-12-24 (and always with ``probe_cells``)."""


class PlannerOutput(NamedTuple):
    """``action`` (0 STOP .. 3 TURN_RIGHT, never STOP from the planner itself), ``short_term_goal``
    (row, col), ``distance_cells`` from the agent to the goal (``inf`` if unreachable), ``field`` the
    distance field over ``window`` = (r0, r1, c0, c1)."""

    action: int
    short_term_goal: tuple[int, int]
    distance_cells: float
    reachable: bool
    field: np.ndarray
    window: tuple[int, int, int, int]
    probing: bool = False
    """Unreachable on the map, and walking into what closes the way (``probe_cells``)."""
    nearest: bool = False
    """Unreachable on the map, and no reachable cell lies nearer to the goal than the agent's
    (``approach_unreachable``): as near as the map lets it come."""


def disk(radius: int) -> np.ndarray:
    r = int(radius)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return ((x * x + y * y) <= r * r + r).astype(np.uint8)


def fmm_distance(traversible: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Distance (cells) from every traversible cell to the goal cells through traversible cells (4-
    connected fast marching, dx = 1); ``inf`` elsewhere and where unreachable."""
    trav = traversible | goal
    if not goal.any():
        return np.full(goal.shape, np.inf)
    phi = np.where(goal, 0.0, 1.0)
    try:
        d = skfmm.distance(np.ma.MaskedArray(phi, ~trav), dx=1.0)
    except ValueError:
        out = np.full(goal.shape, np.inf)
        out[goal] = 0.0
        return out
    out = np.asarray(np.ma.filled(d.astype(float), np.inf))
    out[np.ma.getmaskarray(d) | ~trav] = np.inf
    out[goal] = 0.0
    return out


def line_free(trav: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    n = max(abs(b[0] - a[0]), abs(b[1] - a[1])) * 2 + 1
    rr = np.round(np.linspace(a[0], b[0], n)).astype(int)
    cc = np.round(np.linspace(a[1], b[1], n)).astype(int)
    return bool(trav[rr, cc].all())


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class FMMPlanner:
    """Stateful local planner for one episode (its collision map and current dilation)."""

    def __init__(self, config: PlannerConfig, shape: tuple[int, int], resolution_m: float, turn_angle_deg: float):
        """``turn_angle_deg``: the agent's turn step; it turns while the heading error exceeds about half of it."""
        self.config = config
        self.shape = tuple(shape)
        self.res = resolution_m
        self.turn_angle_deg = float(turn_angle_deg)
        self.reset()

    def reset(self) -> None:
        self.collision = np.zeros(self.shape, bool)
        self.dilation = self.config.dilation_cells
        self._best = math.inf
        self._since_best = 0
        self._goal_key = None
        self._wide = None  # the dilation before a narrow retry lowered it for the current goal
        self._stuck_width = 1
        self._tried_forward = False
        self.replans = 0
        self.window_fallbacks = 0
        """Plans solved on the whole map because no window was enough."""
        self.solves = 0
        """Fast-marching solves so far (a plan takes one, or two when its window had to grow, or more)."""
        self.probes = 0
        """Plans that walked into what sealed the goal off (``probe_cells``)."""
        self._last_action = None  # the last action taken (note_motion), for no_reverse_turn

    def grow(self, top: int, left: int, shape: tuple[int, int]) -> None:
        """Follow a map that grew by ``top`` rows and ``left`` columns at its start, to ``shape``."""
        bottom, right = shape[0] - self.shape[0] - top, shape[1] - self.shape[1] - left
        self.collision = np.pad(self.collision, ((top, bottom), (left, right)))
        self.shape = tuple(shape)
        if self._goal_key is not None and self._goal_key[1] is not None:
            n, (r, c) = self._goal_key
            self._goal_key = (n, (r + top, c + left))

    def note_motion(self, cell: tuple[float, float], yaw: float, action: int, moved_m: float) -> tuple[int, int] | None:
        """After an action: a short forward step marks the cells ahead as blocked. Returns the cell straight
        ahead that the agent bumped into (row, col; for the map's bump memory), or None without a collision."""
        self._last_action = action
        if action != FORWARD:
            return None
        self._tried_forward = True
        if moved_m >= self.config.collision_threshold_m:
            self._stuck_width = 1
            return None
        w = self._stuck_width
        # forward (x, z) = (-sin, -cos) and right (x, z) = (cos, -sin), as (d_row, d_col) = (dz, dx)
        fr, fc = -math.cos(yaw), -math.sin(yaw)
        right = (-math.sin(yaw), math.cos(yaw))
        for i in range(2, 2 + self.config.collision_length_cells):
            for j in range(-w, w + 1):
                r = int(round(cell[0] + fr * i + right[0] * j))
                c = int(round(cell[1] + fc * i + right[1] * j))
                if 0 <= r < self.shape[0] and 0 <= c < self.shape[1]:
                    self.collision[r, c] = True
        self._stuck_width = min(w + 1, 3)
        return int(round(cell[0] + fr * 2)), int(round(cell[1] + fc * 2))

    def traversible(
        self,
        obstacle: np.ndarray,
        visited: np.ndarray | None,
        agent: tuple[int, int],
        collision: np.ndarray | None = None,
        force_agent: bool = True,
    ) -> np.ndarray:
        """Traversible cells of an obstacle (sub)map; ``agent`` is the agent's cell in that (sub)map, whose
        3 x 3 block counts as traversible (``force_agent``) so that an agent inside the dilation can move."""
        ob = (obstacle > 0.5).astype(np.uint8)
        if self.dilation > 0:
            ob = cv2.dilate(ob, disk(self.dilation))
        trav = (ob == 0) & ~(self.collision if collision is None else collision)
        if visited is not None:
            trav |= visited > 0.5
        if force_agent:
            r, c = agent
            trav[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] = True
        return trav

    def _window(self, agent: tuple[int, int], goal_cells: np.ndarray, margin: int) -> tuple[int, int, int, int]:
        ar, ac = agent
        return (
            max(min(ar, int(goal_cells[:, 0].min())) - margin, 0),
            min(max(ar, int(goal_cells[:, 0].max())) + margin + 1, self.shape[0]),
            max(min(ac, int(goal_cells[:, 1].min())) - margin, 0),
            min(max(ac, int(goal_cells[:, 1].max())) + margin + 1, self.shape[1]),
        )

    def _solve(self, obstacle, visited, agent, goal_cells, win):
        """(field, traversible) over the window ``win`` = (r0, r1, c0, c1). The traversible cells are those of
        the whole map (obstacles just outside the window still dilate into it)."""
        self.solves += 1
        r0, r1, c0, c1 = win
        p = self.dilation + 1
        R0, R1, C0, C1 = max(r0 - p, 0), min(r1 + p, self.shape[0]), max(c0 - p, 0), min(c1 + p, self.shape[1])
        sl = (slice(R0, R1), slice(C0, C1))
        big = self.traversible(
            obstacle[sl], None if visited is None else visited[sl], (agent[0] - R0, agent[1] - C0), self.collision[sl]
        )
        trav = big[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0]
        goal = np.zeros(trav.shape, bool)
        goal[goal_cells[:, 0] - r0, goal_cells[:, 1] - c0] = True
        return fmm_distance(trav, goal), trav

    def _solve_windowed(self, obstacle, visited, agent, goal_cells):
        """Solve in a window around agent and goal, never worse than on the whole map. Any path that leaves a
        window of margin m is at least 2 m cells long (it must reach the border and come back), so a windowed
        distance up to 2 m - 2 is the whole-map one; a longer one is solved again with margin d / 2 + 2, and
        an unreachable goal on the whole map. The first margin holds at least the straight line to the goal,
        and a window covering most of the map is the whole map."""
        whole = (0, self.shape[0], 0, self.shape[1])
        if not (self.config.use_window and len(goal_cells)):
            return (whole, *self._solve(obstacle, visited, agent, goal_cells, whole))
        # no path is shorter than the straight line, so start with a margin that can hold it
        ar, ac = agent
        straight = float(np.sqrt(((goal_cells - [ar, ac]) ** 2).sum(1)).min())
        m = max(self.config.window_margin_cells, int(math.ceil(straight / 2)) + 2)
        for _ in range(2):
            win = self._window(agent, goal_cells, m)
            if (win[1] - win[0]) * (win[3] - win[2]) > 0.5 * self.shape[0] * self.shape[1]:
                break  # most of the map: solve it all at once
            field, trav = self._solve(obstacle, visited, agent, goal_cells, win)
            d = float(field[agent[0] - win[0], agent[1] - win[2]])
            if math.isfinite(d) and d <= 2 * m - 2:
                return win, field, trav
            if not math.isfinite(d):
                break
            m = int(math.ceil(d / 2)) + 2
        self.window_fallbacks += 1
        return (whole, *self._solve(obstacle, visited, agent, goal_cells, whole))

    def plan(
        self,
        obstacle: np.ndarray,
        agent_cell: tuple[float, float],
        yaw: float,
        goal_cells: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> PlannerOutput:
        """Plan from ``agent_cell`` (row, col, fractional) towards the goal cells ``goal_cells`` (N, 2)."""
        cfg = self.config
        ar, ac = int(agent_cell[0]), int(agent_cell[1])
        goal_cells = np.asarray(goal_cells, int).reshape(-1, 2)
        inb = (
            (goal_cells[:, 0] >= 0)
            & (goal_cells[:, 0] < self.shape[0])
            & (goal_cells[:, 1] >= 0)
            & (goal_cells[:, 1] < self.shape[1])
        )
        goal_cells = goal_cells[inb]
        key = (len(goal_cells), tuple(goal_cells[0]) if len(goal_cells) else None)
        if key != self._goal_key:
            self._goal_key, self._best, self._since_best = key, math.inf, 0
            if self._wide is not None:  # a new goal: the safety margin again
                self.dilation, self._wide = max(self._wide, self.dilation), None
        win, field, trav = self._solve_windowed(obstacle, visited, (ar, ac), goal_cells)
        r0, r1, c0, c1 = win
        la, lc = ar - r0, ac - c0
        d_agent = float(field[la, lc])
        if not math.isfinite(d_agent) and self.collision.any():
            # collisions closed every way: forget them; a goal the map itself cuts off keeps them (the approach
            # to the nearest reachable cell would bump into the same unmapped obstacle again)
            kept, self.collision = self.collision, np.zeros_like(self.collision)
            w2, f2, t2 = self._solve_windowed(obstacle, visited, (ar, ac), goal_cells)
            d2 = float(f2[ar - w2[0], ac - w2[2]])
            if math.isfinite(d2) or not (cfg.keep_collisions_unreachable or cfg.probe_cells > 0):
                win, field, trav, d_agent = w2, f2, t2, d2
                r0, r1, c0, c1 = win
                la, lc = ar - r0, ac - c0
            else:
                self.collision = kept
        if not math.isfinite(d_agent) and cfg.narrow_retry and self.dilation > cfg.min_dilation_cells:
            wide, self.dilation = self.dilation, cfg.min_dilation_cells
            w2, f2, t2 = self._solve_windowed(obstacle, visited, (ar, ac), goal_cells)
            d2 = float(f2[ar - w2[0], ac - w2[2]])
            if math.isfinite(d2):  # a gap the margin closed: go through it at the body radius
                self._wide = wide if self._wide is None else self._wide
                win, field, trav, d_agent = w2, f2, t2, d2
                r0, r1, c0, c1 = win
                la, lc = ar - r0, ac - c0
            else:
                self.dilation = wide
        # progress bookkeeping and replanning
        if d_agent < self._best - 0.5:
            self._best, self._since_best = d_agent, 0
        elif self._tried_forward:  # turning in place is not being stuck
            self._since_best += 1
        self._tried_forward = False
        if self._since_best >= cfg.stuck_steps:
            self._since_best = 0
            self.replans += 1
            if self.dilation > cfg.min_dilation_cells:
                self.dilation -= 1
        if not math.isfinite(d_agent):
            near = (
                self._nearest_reachable(obstacle, visited, (ar, ac), goal_cells) if cfg.approach_unreachable else None
            )
            if near is not None:
                solved = self._solve_windowed(obstacle, visited, (ar, ac), np.array([near]))
            else:  # as near as the map lets it come: walk into what closes the way (probe_cells), or turn
                probe = cfg.probe_cells > 0 and cfg.approach_unreachable  # (without the approach: anywhere)
                solved = self._probe(obstacle, visited, (ar, ac), goal_cells) if probe else None
            nearest = cfg.approach_unreachable and near is None
            if solved is None:
                return PlannerOutput(LEFT, (ar, ac), math.inf, False, field, (r0, r1, c0, c1), False, nearest)
            win, field, trav = solved
            action, stg = self._step(field, trav, win, agent_cell, yaw)
            return PlannerOutput(action, stg, math.inf, False, field, win, near is None, nearest)
        action, stg = self._step(field, trav, win, agent_cell, yaw)
        return PlannerOutput(action, stg, d_agent, True, field, (r0, r1, c0, c1))

    def _probe(self, obstacle, visited, agent, goal_cells):
        """Standing as near as the map lets it come to a goal the map cuts off: plan again with the mapped
        obstacles forgotten within ``probe_cells`` of the agent (its collision cells kept), so that it walks
        into what closes the way; a real obstacle stops it and is marked (``note_motion``), a phantom of a
        learned map is walked through. None when the goal stays cut off even so."""
        ar, ac = agent
        k = self.config.probe_cells
        ob = np.array(obstacle, copy=True)
        r0, r1, c0, c1 = max(ar - k, 0), min(ar + k + 1, self.shape[0]), max(ac - k, 0), min(ac + k + 1, self.shape[1])
        rr, cc = np.mgrid[r0:r1, c0:c1]
        ob[r0:r1, c0:c1][(rr - ar) ** 2 + (cc - ac) ** 2 <= k * k] = 0
        win, field, trav = self._solve_windowed(ob, visited, agent, goal_cells)
        if not math.isfinite(float(field[ar - win[0], ac - win[2]])):
            return None
        self.probes += 1
        return win, field, trav

    def _nearest_reachable(self, obstacle, visited, agent, goal_cells) -> tuple[int, int] | None:
        """The cell the agent can reach that lies nearest (straight line) to the goal cells, ties to the
        shorter path, among the cells traversible in their own right (not only by the agent's forced-free
        block: the agent would creep into what blocks it); None when none is a cell nearer than the agent."""
        if not len(goal_cells):
            return None
        ar, ac = agent
        own = self.traversible(obstacle, visited, agent, force_agent=False)
        trav = own.copy()
        trav[max(ar - 1, 0) : ar + 2, max(ac - 1, 0) : ac + 2] = True  # the agent's block, as traversible() does
        here = np.zeros(self.shape, bool)
        here[ar, ac] = True
        reach = fmm_distance(trav, here)
        self.solves += 1
        goal = np.ones(self.shape, np.uint8)
        goal[goal_cells[:, 0], goal_cells[:, 1]] = 0
        to_goal = cv2.distanceTransform(goal, cv2.DIST_L2, 5)
        ok = np.isfinite(reach) & own
        score = np.where(ok, to_goal, np.inf)
        best = float(score.min())
        if not math.isfinite(best) or best > to_goal[ar, ac] - 1.0:
            return None
        cand = np.argwhere(score <= best + 1e-6)
        k = int(np.argmin(reach[cand[:, 0], cand[:, 1]]))
        return int(cand[k, 0]), int(cand[k, 1])

    def _step(self, field, trav, win, agent_cell, yaw) -> tuple[int, tuple[int, int]]:
        """The action and the short-term goal (map cell) of a solved distance field over window ``win``."""
        cfg = self.config
        r0, r1, c0, c1 = win
        la, lc = int(agent_cell[0]) - r0, int(agent_cell[1]) - c0
        # short-term goal: the farthest point, within step_size of the agent, of the descent path that the
        # agent can reach in a straight traversible line
        s = cfg.step_size_cells
        path = self._descend(field, la, lc, 3 * s)
        stg = tuple(path[1]) if len(path) > 1 else (la, lc)
        for r, c in path[1:]:
            if (r - la) ** 2 + (c - lc) ** 2 > s * s:
                break
            if line_free(trav, (la, lc), (r, c)):
                stg = (r, c)
        dr = stg[0] + 0.5 - (agent_cell[0] - r0)
        dc = stg[1] + 0.5 - (agent_cell[1] - c0)
        if abs(dr) < 1e-6 and abs(dc) < 1e-6:
            action = FORWARD
        else:
            want = math.atan2(-dc, -dr)  # yaw whose forward (-sin, -cos) in (x, z) = (col, row) points at it
            err = wrap(want - yaw)
            # a little over half a turn, so that an error of exactly half a turn cannot flip-flop
            half = 0.55 * math.radians(self.turn_angle_deg)
            action = LEFT if err > half else RIGHT if err < -half else FORWARD
            undoes = (action, self._last_action) in ((LEFT, RIGHT), (RIGHT, LEFT))
            if cfg.no_reverse_turn and undoes and abs(err) < math.radians(self.turn_angle_deg):
                action = FORWARD  # the last turn overshot: as near as a turn gets
        return action, (stg[0] + r0, stg[1] + c0)

    @staticmethod
    def _descend(f: np.ndarray, r: int, c: int, max_len: int) -> list[tuple[int, int]]:
        """Steepest descent over 8-neighbours of a distance field from (r, c)."""
        pts = [(r, c)]
        H, W = f.shape
        for _ in range(max_len):
            if not math.isfinite(f[r, c]) or f[r, c] <= 0:
                break
            best, br, bc = f[r, c], r, c
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if (dr or dc) and 0 <= rr < H and 0 <= cc < W and f[rr, cc] < best:
                        best, br, bc = f[rr, cc], rr, cc
            if (br, bc) == (r, c):
                break
            r, c = br, bc
            pts.append((r, c))
        return pts

    def path(self, out: PlannerOutput, agent_cell: tuple[float, float], max_len: int = 2000) -> np.ndarray:
        """Cells (N, 2) along the steepest descent of the last plan's field from the agent (for display)."""
        r0, r1, c0, c1 = out.window
        pts = self._descend(out.field, int(agent_cell[0]) - r0, int(agent_cell[1]) - c0, max_len)
        return np.asarray(pts) + [r0, c0]
