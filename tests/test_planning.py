import math

import numpy as np
import pytest

from planning.fmm import FORWARD, LEFT, RIGHT, FMMPlanner, PlannerConfig, fmm_distance
from planning.frontier import FrontierConfig, FrontierPolicy
from tests.test_navgrid import dijkstra


def room_map(n=80, wall=True):
    ob = np.zeros((n, n), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    if wall:
        ob[: n - 20, n // 2] = 1  # a wall from the top, open at the bottom
    return ob


def test_fmm_distance_against_dijkstra_and_unreachable():
    ob = room_map()
    trav = ob < 0.5
    goal = np.zeros_like(trav)
    goal[10, 60] = True
    d = fmm_distance(trav, goal)
    ref = dijkstra(trav, (10, 60), 1.0)
    fin = np.isfinite(ref) & (ref > 5)
    assert np.array_equal(np.isfinite(d), np.isfinite(ref))
    r = d[fin] / ref[fin]
    assert 0.93 < r.min() and r.max() < 1.06
    assert not np.isfinite(d[0, 0])  # obstacle cell


@pytest.mark.parametrize("goal_col,expect", [(40, FORWARD), (10, LEFT), (70, RIGHT)])
def test_action_towards_the_goal(goal_col, expect):
    # agent at row 60 facing -Z (yaw 0): "forward" is towards smaller rows, left is towards smaller columns
    ob = room_map(wall=False)
    pl = FMMPlanner(PlannerConfig(), ob.shape, 0.05, 10.0)
    row = 10 if expect == FORWARD else 60
    out = pl.plan(ob, (60.5, 40.5), 0.0, np.array([[row, goal_col]]))
    assert out.reachable and out.action == expect


def simulate(ob, start, goal, yaw=0.0, steps=400, window=True):
    """A kinematic agent on the grid (0.25 m = 5 cells per forward step, 10 deg turns)."""
    pl = FMMPlanner(PlannerConfig(use_window=window), ob.shape, 0.05, 10.0)
    r, c = start
    for _ in range(steps):
        out = pl.plan(ob, (r, c), yaw, np.array([goal]))
        assert out.reachable
        if out.distance_cells < 3:
            return True, (r, c)
        sr, sc = out.short_term_goal
        assert ob[sr, sc] < 0.5  # never a short-term goal inside an obstacle
        if out.action == LEFT:
            yaw += math.radians(10)
        elif out.action == RIGHT:
            yaw -= math.radians(10)
        else:
            nr, nc = r - 5 * math.cos(yaw), c - 5 * math.sin(yaw)
            path = np.linspace([r, c], [nr, nc], 11)
            if all(ob[int(p[0]), int(p[1])] < 0.5 for p in path):
                moved = 0.25
                r, c = nr, nc
            else:
                moved = 0.0
            pl.note_motion((r, c), yaw, FORWARD, moved)
        assert ob[int(r), int(c)] < 0.5
    return False, (r, c)


@pytest.mark.parametrize("window", [True, False])
def test_planner_goes_around_a_wall(window):
    ob = room_map()
    ok, _ = simulate(ob, (10.5, 20.5), (10, 60), window=window)
    assert ok


def test_collision_marks_cells_ahead():
    pl = FMMPlanner(PlannerConfig(), (50, 50), 0.05, 10.0)
    pl.note_motion((25.0, 25.0), 0.0, FORWARD, 0.0)  # facing -Z: cells above the agent
    rows, cols = np.nonzero(pl.collision)
    assert len(rows) > 0 and rows.max() < 25 and abs(cols.mean() - 25) < 1.5
    pl.reset()
    pl.note_motion((25.0, 25.0), 0.0, FORWARD, 0.25)
    assert not pl.collision.any()


def test_frontier_policy_picks_the_open_side_and_keeps_its_goal():
    ob = np.zeros((100, 100), np.float32)
    ex = np.zeros((100, 100), np.float32)
    ex[20:60, 20:60] = 1
    ob[20:60, 20] = ob[20, 20:60] = ob[59, 20:60] = 1  # walls on three sides, open at column 59
    pol = FrontierPolicy(FrontierConfig())
    g = pol(ob, ex, (40, 30))
    assert g is not None and g[1] >= 55 and 25 < g[0] < 55
    # a little more explored: the goal stays (hysteresis)
    ex[20:60, 59:62] = 1
    assert pol(ob, ex, (40, 30)) == g or abs(pol.goal[1] - g[1]) <= 10
    pol.forget_goal()
    assert pol.blacklist and pol.goal is None


def test_a_gap_the_safety_margin_closes_is_tried_at_the_body_radius():
    ob = np.zeros((100, 100), np.float32)
    ob[50, :45] = ob[50, 51:] = 1  # a wall with a 6-cell gap: closed at dilation 3, open at 2
    goal = np.array([[80, 48]])
    strict = FMMPlanner(PlannerConfig(narrow_retry=False), ob.shape, 0.05, 10.0)
    assert not strict.plan(ob, (20.5, 48.5), 0.0, goal).reachable
    pl = FMMPlanner(PlannerConfig(narrow_retry=True), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (20.5, 48.5), 0.0, goal)
    assert out.reachable and pl.dilation == 2
    # the path goes through the gap: about the straight line (60 cells), not around the map
    assert 58 <= out.distance_cells <= 64
    # a goal on this side: the safety margin is back
    near = pl.plan(ob, (20.5, 48.5), 0.0, np.array([[20, 80]]))
    assert near.reachable and pl.dilation == 3
    # a wall with no gap is unreachable at any dilation, and the margin stays
    ob[50, :] = 1
    pl2 = FMMPlanner(PlannerConfig(approach_unreachable=False, narrow_retry=True), ob.shape, 0.05, 10.0)
    assert not pl2.plan(ob, (20.5, 48.5), 0.0, goal).reachable and pl2.dilation == 3


def _corridor(pad_cols: int = 0):
    """A 40-cell-wide corridor, explored from column 20 to 179: a 20-cell door in the wall at its left end, the
    right end open (a bigger frontier)."""
    ob = np.zeros((200, 220 + pad_cols), np.float32)
    ex = np.zeros_like(ob)
    c = pad_cols
    ex[80:120, c + 20 : c + 180] = 1
    ob[79, c + 20 : c + 180] = ob[120, c + 20 : c + 180] = 1
    ob[80:90, c + 20] = ob[110:120, c + 20] = 1
    return ob, ex


def test_frontier_start_prior_searches_outward_from_the_start():
    ob, ex = _corridor()
    plain = FrontierPolicy(FrontierConfig(), 0.05)
    prior = FrontierPolicy(FrontierConfig(start_distance_scale_m=0.5), 0.05)
    for pol in (plain, prior):
        pol(ob, ex, (100, 30))  # the first call: the start
    # the agent walked to the right end: the big frontier there is near it, the door is near the start
    assert plain(ob, ex, (100, 150))[1] > 150
    prior.goal = None
    assert prior(ob, ex, (100, 150))[1] < 40
    # the map grows by 120 columns at its left: the start moves with it
    prior.shift(0, 120)
    prior.goal = None
    ob2, ex2 = _corridor(pad_cols=120)
    assert prior(ob2, ex2, (100, 270))[1] < 160
    prior.reset()  # a new episode: its first call is the new start
    assert prior.start is None
    prior(ob, ex, (100, 170))
    assert prior(ob, ex, (100, 170))[1] > 150


def test_no_frontier_when_closed():
    ob = np.zeros((60, 60), np.float32)
    ex = np.zeros((60, 60), np.float32)
    ex[10:50, 10:50] = 1
    ob[10:50, 10] = ob[10:50, 49] = ob[10, 10:50] = ob[49, 10:50] = 1
    assert FrontierPolicy()(ob, ex, (30, 30)) is None


# ---------------------------------------------------------------- windowed plans are never worse
def _walls_with_openings(rng, n=220):
    ob = np.zeros((n, n), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    for _ in range(rng.integers(2, 6)):
        if rng.random() < 0.5:
            r = rng.integers(20, n - 20)
            ob[r, 1:-1] = 1
            for _ in range(rng.integers(1, 3)):
                c = rng.integers(5, n - 15)
                ob[r, c : c + rng.integers(8, 14)] = 0
        else:
            c = rng.integers(20, n - 20)
            ob[1:-1, c] = 1
            for _ in range(rng.integers(1, 3)):
                r = rng.integers(5, n - 15)
                ob[r : r + rng.integers(8, 14), c] = 0
    return ob


def _maze(rng, cells=9, size=22):
    """A perfect maze (recursive backtracker) on cells x cells rooms of ``size`` map cells, walls 2 cells."""
    n = cells * size + 2
    ob = np.ones((n, n), np.float32)
    seen = np.zeros((cells, cells), bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        r, c = stack[-1]
        nb = [
            (r + dr, c + dc)
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= r + dr < cells and 0 <= c + dc < cells and not seen[r + dr, c + dc]
        ]
        if not nb:
            stack.pop()
            continue
        nr, nc = nb[rng.integers(len(nb))]
        seen[nr, nc] = True
        r0, c0 = 1 + min(r, nr) * size + 2, 1 + min(c, nc) * size + 2
        r1, c1 = 1 + max(r, nr) * size + size, 1 + max(c, nc) * size + size
        ob[r0:r1, c0:c1] = 0
        stack.append((nr, nc))
    for r in range(cells):
        for c in range(cells):
            ob[1 + r * size + 2 : 1 + (r + 1) * size, 1 + c * size + 2 : 1 + (c + 1) * size] = 0
    return ob


def _free_cell(rng, trav):
    cells = np.argwhere(trav)
    return tuple(cells[rng.integers(len(cells))])


@pytest.mark.parametrize("kind", ["walls", "maze"])
def test_windowed_plans_equal_whole_map_plans(kind):
    rng = np.random.default_rng(7 if kind == "walls" else 8)
    fallbacks, cases = 0, 0
    for _ in range(12):
        ob = _walls_with_openings(rng) if kind == "walls" else _maze(rng)
        whole = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0)
        free = whole.traversible(ob, None, (0, 0)) & (ob < 0.5)
        for _ in range(4):
            a, g = _free_cell(rng, free), _free_cell(rng, free)
            yaw = float(rng.uniform(-math.pi, math.pi))
            win = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=20), ob.shape, 0.05, 10.0)
            ref = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0)
            agent = (a[0] + 0.5, a[1] + 0.5)
            o1, o2 = win.plan(ob, agent, yaw, np.array([g])), ref.plan(ob, agent, yaw, np.array([g]))
            cases += 1
            fallbacks += win.window_fallbacks
            assert o1.reachable == o2.reachable
            if not o2.reachable:
                continue
            assert math.isclose(o1.distance_cells, o2.distance_cells, rel_tol=1e-9, abs_tol=1e-9)
            if o1.action != o2.action:  # equal-cost alternatives: both short-term goals as close to the goal
                f = o2.field
                assert math.isclose(f[o1.short_term_goal], f[o2.short_term_goal], rel_tol=1e-6)
    assert cases == 48 and fallbacks > 0  # the windows really were too small for some detours


@pytest.mark.parametrize(
    "openings,extra_wall,agent,goal,margin",
    [
        ([(280, 290)], None, (140.5, 40.5), (160, 40), 60),  # the only way round leaves the window
        # a way inside the window (behind a wall: 92 cells), a shorter one outside (77 cells)
        ([(32, 43), (92, 107)], (120, 150, 45), (140.5, 60.5), (160, 60), 30),
    ],
)
def test_a_detour_out_of_the_window_is_found(openings, extra_wall, agent, goal, margin):
    """300 x 300 map, a long wall with openings; the goal is just across the wall."""
    ob = np.zeros((300, 300), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    ob[150, 1:-1] = 1
    for c0, c1 in openings:
        ob[150, c0:c1] = 0
    if extra_wall is not None:
        r0, r1, c = extra_wall
        ob[r0:r1, c] = 1
    out = {}
    for w in (True, False):
        pl = FMMPlanner(PlannerConfig(use_window=w, window_margin_cells=margin), ob.shape, 0.05, 10.0)
        out[w] = pl.plan(ob, agent, 0.0, np.array([goal]))
    assert out[True].reachable and out[False].reachable
    assert out[True].distance_cells == out[False].distance_cells
    assert out[True].action == out[False].action
