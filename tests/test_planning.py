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


def test_no_frontier_when_closed():
    ob = np.zeros((60, 60), np.float32)
    ex = np.zeros((60, 60), np.float32)
    ex[10:50, 10:50] = 1
    ob[10:50, 10] = ob[10:50, 49] = ob[10, 10:50] = ob[49, 10:50] = 1
    assert FrontierPolicy()(ob, ex, (30, 30)) is None
