"""The FMM planner's rules one by one, with hand-worked expectations: defaults, the collision strip, the
dilation that shrinks when stuck, collisions that close every way, the turn threshold, short-term goals
with line of sight, the displayed path, and a map that grows."""

import math

import numpy as np
import pytest

from planning.fmm import FORWARD, LEFT, RIGHT, STOP, FMMPlanner, PlannerConfig, disk, fmm_distance, line_free


def empty(n=60):
    ob = np.zeros((n, n), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    return ob


def planner(shape=(60, 60), **kw):
    return FMMPlanner(PlannerConfig(**kw), shape, 0.05, 10.0)


def test_defaults_are_the_documented_ones():
    c = PlannerConfig()
    assert (c.step_size_cells, c.dilation_cells, c.min_dilation_cells, c.goal_radius_cells) == (10, 3, 2, 2)
    assert (c.collision_threshold_m, c.collision_length_cells, c.stuck_steps) == (0.20, 3, 10)
    assert c.use_window and c.window_margin_cells == 60 and c.approach_unreachable


def test_disk_and_line_free():
    assert disk(1).tolist() == [[1, 1, 1], [1, 1, 1], [1, 1, 1]]  # x^2 + y^2 <= r^2 + r
    assert disk(2).sum() == 21 and disk(0).tolist() == [[1]]
    trav = np.ones((10, 10), bool)
    trav[5, 3:7] = False
    assert line_free(trav, (2, 2), (2, 8)) and not line_free(trav, (2, 5), (8, 5))
    assert line_free(trav, (4, 0), (6, 0))


def test_fmm_distance_without_goal_or_with_an_unreachable_one():
    trav = np.ones((20, 20), bool)
    assert np.isinf(fmm_distance(trav, np.zeros_like(trav))).all()
    trav[10, :] = False
    goal = np.zeros_like(trav)
    goal[2, 2] = True
    d = fmm_distance(trav, goal)
    assert d[2, 2] == 0 and math.isclose(d[2, 7], 5.0, rel_tol=0.02) and np.isinf(d[15, 15]) and np.isinf(d[10, 5])


def test_the_collision_strip_ahead_and_its_growing_width():
    pl = planner()
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.05)  # facing -Z (up the rows): cells 2..4 ahead, width 3
    rows, cols = np.nonzero(pl.collision)
    assert set(rows.tolist()) == {26, 27, 28} and set(cols.tolist()) == {29, 30, 31}
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.05)  # still stuck: width 5
    assert set(np.nonzero(pl.collision)[1].tolist()) == {28, 29, 30, 31, 32}
    for _ in range(3):
        pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.05)
    assert set(np.nonzero(pl.collision)[1].tolist()) == set(range(27, 34))  # width capped at 7
    pl.reset()
    pl.note_motion((30.0, 30.0), math.pi / 2, FORWARD, 0.19)  # facing -X: the strip is to the left
    rows, cols = np.nonzero(pl.collision)
    assert set(cols.tolist()) == {26, 27, 28} and set(rows.tolist()) == {29, 30, 31}
    pl.reset()
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.20)  # moved the threshold: no collision
    pl.note_motion((30.0, 30.0), 0.0, LEFT, 0.0)  # turns never collide
    assert not pl.collision.any()
    pl.note_motion((1.0, 1.0), 0.0, FORWARD, 0.0)  # at the map's edge: nothing outside is written
    assert not pl.collision.any()


def test_actions_turn_beyond_0_55_of_a_turn_step():
    ob = empty()
    for deg, expect in ((5.4, FORWARD), (5.6, LEFT), (-5.6, RIGHT), (-5.4, FORWARD), (170.0, LEFT)):
        pl = planner()
        # goal straight ahead at yaw 0 (up the rows); the agent is turned by -deg, so the goal is deg to its left
        out = pl.plan(ob, (50.5, 30.5), -math.radians(deg), np.array([[10, 30]]))
        assert out.reachable and out.action == expect, (deg, out.action)
    out = planner().plan(ob, (50.5, 30.5), 0.0, np.array([[10, 30]]))
    assert out.short_term_goal == (40, 30)  # step_size_cells ahead, in line of sight
    assert math.isclose(out.distance_cells, 40.0, rel_tol=0.03)


def test_short_term_goal_stays_in_line_of_sight_around_a_corner():
    ob = empty()
    ob[20:41, 35] = 1  # a wall between the agent and the goal
    out = planner(dilation_cells=1, min_dilation_cells=1).plan(ob, (30.5, 30.5), 0.0, np.array([[30, 45]]))
    r, c = out.short_term_goal
    assert out.reachable and line_free(np.ones_like(ob, bool) & (ob < 0.5), (30, 30), (r, c))
    assert (r - 30) ** 2 + (c - 30) ** 2 <= 100 and ob[r, c] == 0


def test_out_of_map_goal_cells_are_dropped():
    out = planner().plan(empty(), (30.5, 30.5), 0.0, np.array([[-5, 30], [200, 30]]))
    assert not out.reachable and out.action == LEFT and math.isinf(out.distance_cells)
    out = planner().plan(empty(), (30.5, 30.5), 0.0, np.array([[-5, 30], [10, 30]]))
    assert out.reachable
    for bad in ([-1, 30], [30, -1], [60, 30], [30, 60]):  # one cell off each edge of a map without walls
        for window in (True, False):
            out = planner(use_window=window).plan(np.zeros((60, 60), np.float32), (30.5, 30.5), 0.0, np.array([bad]))
            assert not out.reachable, (bad, window)


def test_stuck_forward_steps_shrink_the_dilation_to_the_body_radius():
    ob = empty()
    pl = planner(stuck_steps=3)
    goal = np.array([[10, 30]])
    for _ in range(3):
        pl.note_motion((50.0, 30.0), 0.0, FORWARD, 0.25)  # "moved" but the plan does not improve
        pl.plan(ob, (50.5, 30.5), 0.0, goal)
    assert pl.dilation == 3 and pl.replans == 0  # the first plan set the best, two without progress
    pl.note_motion((50.0, 30.0), 0.0, FORWARD, 0.25)
    pl.plan(ob, (50.5, 30.5), 0.0, goal)
    assert pl.dilation == 2 and pl.replans == 1  # the third without progress
    for _ in range(20):
        pl.note_motion((50.0, 30.0), 0.0, FORWARD, 0.25)
        pl.plan(ob, (50.5, 30.5), 0.0, goal)
    assert pl.dilation == 2 and pl.replans == 7  # never below min_dilation_cells
    pl2 = planner(stuck_steps=3)
    for _ in range(10):  # turning in place is not being stuck
        pl2.note_motion((50.0, 30.0), 0.0, LEFT, 0.0)
        pl2.plan(ob, (50.5, 30.5), 0.0, goal)
    assert pl2.dilation == 3 and pl2.replans == 0


def test_collisions_that_close_every_way_are_forgotten():
    ob = empty()
    ob[30, 1:-1] = 1
    ob[30, 25:35] = 0  # one gap
    pl = planner(dilation_cells=1, min_dilation_cells=1)
    pl.collision[28:33, 24:36] = True  # collision marks over the gap
    out = pl.plan(ob, (50.5, 30.5), 0.0, np.array([[10, 30]]))
    assert out.reachable and not pl.collision.any()
    pl.collision[45:55, 10:12] = True  # marks that do not block the goal stay
    pl.plan(ob, (50.5, 30.5), 0.0, np.array([[10, 30]]))
    assert pl.collision.any()


def test_visited_cells_and_the_agent_block_are_traversible():
    ob = empty()
    ob[28:33, 28:33] = 1  # the agent stands in an obstacle blob
    pl = planner()
    trav = pl.traversible(ob, None, (30, 30))
    assert trav[29:32, 29:32].all() and not trav[28, 28]
    visited = np.zeros_like(ob)
    visited[27, 30] = 1
    visited[27, 28] = 0.5  # not above one half: not visited
    ob[45, 45] = 0.5  # nor an obstacle
    trav = pl.traversible(ob, visited, (30, 30))
    assert trav[27, 30] and not trav[27, 28] and trav[45, 45]


def test_the_displayed_path_descends_to_the_goal():
    pl = planner(use_window=False)
    out = pl.plan(empty(), (50.5, 30.5), 0.0, np.array([[10, 30]]))
    path = pl.path(out, (50.5, 30.5))
    assert tuple(path[0]) == (50, 30) and tuple(path[-1]) == (10, 30)
    assert len(path) == 41 and (np.diff(path[:, 0]) == -1).all()
    assert out.field[tuple(path[-1])] == 0


def test_a_grown_map_keeps_collisions_and_goal_progress():
    pl = planner()
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.0)
    before = np.argwhere(pl.collision)
    pl.plan(empty(), (30.5, 30.5), 0.0, np.array([[10, 30]]))
    best = pl._best
    pl.grow(5, 7, (80, 90))
    assert pl.shape == (80, 90) and pl.collision.shape == (80, 90)
    assert np.array_equal(np.argwhere(pl.collision), before + [5, 7])
    ob = np.pad(empty(), ((5, 15), (7, 23)))
    pl.plan(ob, (35.5, 37.5), 0.0, np.array([[15, 37]]))  # the same goal, shifted: progress is kept
    assert pl._best <= best + 1e-9


@pytest.mark.parametrize("yaw,expect", [(0.0, FORWARD), (math.pi, RIGHT), (math.pi / 2, RIGHT)])
def test_a_near_goal_ahead_behind_or_to_the_left(yaw, expect):  # behind: wrap puts +-180 at -180
    ob = empty()
    out = planner().plan(ob, (30.5, 30.5), yaw, np.array([[28, 30]]))
    assert out.reachable and out.action == expect


# ------------------------------------------------------------- what the mutation report asked for
def test_action_ids_are_habitats():
    assert (STOP, FORWARD, LEFT, RIGHT) == (0, 1, 2, 3)


def wide(rows=60, cols=200):
    """A non-square room (rows != cols), so that swapped shape indices show."""
    ob = np.zeros((rows, cols), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    return ob


def test_non_square_maps_plan_and_keep_goals_in_bounds():
    ob = wide()
    pl = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (30.5, 20.5), -math.pi / 2, np.array([[30, 180]]))  # far to the right (+columns)
    assert out.reachable and math.isclose(out.distance_cells, 160.0, rel_tol=0.03) and out.action == FORWARD
    assert pl.traversible(ob, None, (30, 20)).shape == ob.shape
    assert not pl.plan(ob, (30.5, 20.5), 0.0, np.array([[30, 205]])).reachable  # a column beyond the map
    assert not pl.plan(ob, (30.5, 20.5), 0.0, np.array([[65, 100]])).reachable  # a row beyond the map
    pl.note_motion((30.0, 190.0), -math.pi / 2, FORWARD, 0.0)  # facing +X at the right wall: marks in bounds only
    assert pl.collision.shape == ob.shape and np.nonzero(pl.collision)[1].max() < 200


def test_windowed_plans_report_map_coordinates_and_grow_their_window_once():
    ob = np.zeros((300, 400), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    ob[150, 1:-1] = 1
    ob[150, 32:43] = 0  # a way inside the first window, behind a wall (92 cells)
    ob[150, 92:107] = 0  # a shorter one outside it (77 cells)
    ob[120:150, 45] = 1
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=30), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (140.5, 60.5), 0.0, np.array([[160, 60]]))
    assert out.reachable and pl.solves == 2 and pl.window_fallbacks == 0  # grown once, no whole-map solve
    # the grown margin is d / 2 + 2 for the distance d found in the first window (rows 110..190, columns
    # 30..90: margin 30 around agent and goal), here computed from the whole map's traversible cells
    trav = FMMPlanner(PlannerConfig(), ob.shape, 0.05, 10.0).traversible(ob, None, (140, 60))[110:191, 30:91]
    goal = np.zeros_like(trav)
    goal[160 - 110, 60 - 30] = True
    d1 = fmm_distance(trav, goal)[140 - 110, 60 - 30]
    assert 90 < d1 < 100
    m2 = math.ceil(d1 / 2) + 2
    assert out.window == (140 - m2, 160 + m2 + 1, 60 - m2, 60 + m2 + 1)
    r0, r1, c0, c1 = out.window
    assert r0 > 0 and c0 > 0 and (r1, c1) != (300, 400)
    sr, sc = out.short_term_goal  # in map coordinates: near the agent, towards the nearer opening (right)
    assert 0 < (sr - 140) ** 2 + (sc - 60) ** 2 <= 100 and sc > 60
    path = pl.path(out, (140.5, 60.5))
    assert tuple(path[0]) == (140, 60) and tuple(path[-1]) == (160, 60)
    assert abs(len(path) - out.distance_cells) < 15
    ref = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0).plan(
        ob, (140.5, 60.5), 0.0, np.array([[160, 60]])
    )
    assert out.distance_cells == pytest.approx(ref.distance_cells, rel=1e-9)


def test_the_window_is_re_solved_exactly_above_two_margins():
    """Detours of length just below and just above 2 m - 2 cells (m = 30, straight line 20 cells): the
    first is trusted, the second solved again in a grown window."""
    seen = set()
    for o in range(45, 80):
        ob = np.zeros((200, 200), np.float32)
        ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
        ob[100, 1:-1] = 1
        ob[100, o : o + 10] = 0
        d = (
            FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0)
            .plan(ob, (90.5, 50.5), 0.0, np.array([[110, 50]]))
            .distance_cells
        )
        pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=30), ob.shape, 0.05, 10.0)
        out = pl.plan(ob, (90.5, 50.5), 0.0, np.array([[110, 50]]))
        assert out.distance_cells == pytest.approx(d, rel=1e-9)
        if 50 < d <= 58:
            assert pl.solves == 1, (o, d)
            seen.add("trusted")
        elif 58 < d < 66:
            assert pl.solves == 2 and pl.window_fallbacks == 0, (o, d)
            seen.add("grown")
    assert seen == {"trusted", "grown"}


def test_an_unreachable_goal_falls_back_to_the_whole_map_once():
    ob = wide()
    ob[:, 100] = 1  # a wall with no opening
    cfg = PlannerConfig(use_window=True, window_margin_cells=10, approach_unreachable=False, narrow_retry=False)
    pl = FMMPlanner(cfg, ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (30.5, 90.5), 0.0, np.array([[30, 110]]))
    assert not out.reachable and out.window == (0, 60, 0, 200) and pl.window_fallbacks == 1 and pl.solves == 2


def test_line_free_samples_every_cell():
    trav = np.ones((20, 20), bool)
    trav[2, 3] = False
    assert not line_free(trav, (2, 0), (2, 10))  # a single blocked cell on a long line
    trav = np.ones((20, 20), bool)
    trav[7, 4] = False
    assert not line_free(trav, (1, 1), (13, 7))
    assert line_free(trav, (1, 1), (1, 15)) and line_free(trav, (0, 0), (0, 0))


def test_stop_and_turns_never_mark_collisions_and_a_good_step_resets_the_width():
    pl = planner()
    for a in (STOP, LEFT, RIGHT):
        pl.note_motion((30.0, 30.0), 0.0, a, 0.0)
    assert not pl.collision.any()
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.0)
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.0)  # width 5 now
    pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.25)  # a good step: back to width 3
    pl.collision[:] = False
    pl.note_motion((40.0, 30.0), 0.0, FORWARD, 0.0)
    assert set(np.nonzero(pl.collision)[1].tolist()) == {29, 30, 31}


def test_a_new_goal_resets_the_progress_bookkeeping():
    ob = empty()
    pl = planner(stuck_steps=50)
    for _ in range(3):
        pl.note_motion((50.0, 30.0), 0.0, FORWARD, 0.25)
        pl.plan(ob, (50.5, 30.5), 0.0, np.array([[10, 30]]))
    assert pl._since_best == 2
    pl.note_motion((50.0, 30.0), 0.0, FORWARD, 0.25)
    pl.plan(ob, (50.5, 30.5), 0.0, np.array([[10, 40]]))  # another goal
    assert pl._since_best == 0 and pl._goal_key == (1, (10, 40))


def test_growth_shifts_the_goal_key_and_survives_a_plan_without_goal_cells():
    pl = planner()
    pl.plan(empty(), (30.5, 30.5), 0.0, np.array([[10, 20]]))
    pl.grow(6, 7, (72, 81))  # shifts whose bits overlap the goal's (10 + 6 = 16, 20 + 7 = 27)
    assert pl._goal_key == (1, (16, 27))
    other = planner()
    other.plan(empty(), (30.5, 30.5), 0.0, np.array([[-5, -5]]))  # no goal cell inside the map
    other.grow(2, 3, (65, 70))
    assert other.shape == (65, 70) and other._goal_key == (0, None)


def test_dilation_of_one_cell_and_the_forced_free_agent_block():
    ob = empty()
    ob[30, 40] = 1
    pl = planner(dilation_cells=1, min_dilation_cells=1)
    trav = pl.traversible(ob, None, (10, 10))
    assert not trav[30, 39] and not trav[31, 40] and trav[30, 38]
    ob2 = empty()
    ob2[25:36, 25:36] = 1
    trav = pl.traversible(ob2, None, (30, 30))
    assert trav[29:32, 29:32].all() and not trav[28, 30] and not trav[32, 30] and not trav[30, 28] and not trav[30, 32]
    edge = planner(shape=(10, 10), dilation_cells=1, min_dilation_cells=1).traversible(
        np.ones((10, 10), np.float32), None, (0, 0)
    )
    assert edge[0:2, 0:2].all() and edge.sum() == 4


@pytest.mark.parametrize("off,expect", [(5.4, FORWARD), (5.6, LEFT), (-5.6, RIGHT)])
def test_turn_threshold_on_a_diagonal(off, expect):
    # the goal lies up and to the left at 45 deg (yaw +45 deg faces it); a short-term goal at the cell's centre
    ob = empty(80)
    pl = planner(shape=(80, 80), step_size_cells=10)
    out = pl.plan(ob, (60.5, 60.5), math.radians(45.0 - off), np.array([[40, 40]]))
    sr, sc = out.short_term_goal
    assert sr - 60 == sc - 60 and out.action == expect


def open_map(rows, cols):
    ob = np.zeros((rows, cols), np.float32)
    ob[0, :] = ob[-1, :] = ob[:, 0] = ob[:, -1] = 1
    return ob


@pytest.mark.parametrize(
    "agent,goal,window",
    [
        # a straight line of 151 cells: margin ceil(151 / 2) + 2 = 78
        ((200.5, 100.5), (200, 251), (122, 279, 22, 330)),
        # margin 30 around the box of agent (200, 250) and goal (210, 260): rows 170..240, cols 220..290
        ((200.5, 250.5), (210, 260), (170, 241, 220, 291)),
        # clamped at the top-left corner of the map (to 0, not 1)
        ((10.5, 12.5), (20, 5), (0, 51, 0, 43)),
        # clamped at the bottom-right corner
        ((395.5, 495.5), (385, 480), (355, 400, 450, 500)),
        # the straight line (150 cells) needs a margin of ceil(150 / 2) + 2 = 77 > 30
        ((200.5, 100.5), (200, 250), (123, 278, 23, 328)),
    ],
)
def test_the_first_window_is_the_margin_around_agent_and_goal(agent, goal, window):
    ob = open_map(400, 500)
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=30), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, agent, 0.0, np.array([goal]))
    assert out.window == window and pl.solves == 1 and pl.window_fallbacks == 0
    assert tuple(pl.path(out, agent)[0]) == (int(agent[0]), int(agent[1]))  # the displayed path starts at the agent
    ref = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0).plan(ob, agent, 0.0, np.array([goal]))
    # the same plan as on the whole map, reported in map coordinates
    assert out.action == ref.action and out.short_term_goal == ref.short_term_goal
    assert out.distance_cells == pytest.approx(ref.distance_cells, rel=1e-9)


@pytest.mark.parametrize(
    "shape,agent,goal,window",
    [
        # 100 x 160 (half: 8000 cells): rows 20..80, columns 30..130: 61 x 101 = 6161 cells
        ((100, 160), (50.5, 100.5), (50, 60), (20, 81, 30, 131)),
        # 160 x 100 (half: 8000): rows 50..110, columns 0..90: 61 x 91 = 5551, under half of 160 x 100 only
        ((160, 100), (80.5, 60.5), (80, 10), (50, 111, 0, 91)),
    ],
)
def test_windows_under_half_of_a_non_square_map_stay_windows(shape, agent, goal, window):
    ob = open_map(*shape)
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=30), ob.shape, 0.05, 10.0)
    assert pl.plan(ob, agent, 0.0, np.array([goal])).window == window


def test_a_window_over_half_the_map_away_from_column_0_is_the_whole_map():
    # margin 25, straight line 53.9 cells: margin 29; rows 11..89, columns 1..99: 79 x 99 = 7821 > 5000
    ob = open_map(100, 100)
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=25), ob.shape, 0.05, 10.0)
    assert pl.plan(ob, (40.5, 80.5), 0.0, np.array([[60, 30]])).window == (0, 100, 0, 100) and pl.solves == 1


def test_a_window_of_exactly_half_the_map_stays_a_window():
    # 100 x 41 map, margin 20: rows 20..69, columns 0..40: 50 x 41 = 2050 = half of 4100
    ob = open_map(100, 41)
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=20), ob.shape, 0.05, 10.0)
    assert pl.plan(ob, (40.5, 20.5), 0.0, np.array([[49, 20]])).window == (20, 70, 0, 41)


@pytest.mark.parametrize("goal_col,whole", [(50, False), (52, True)])
def test_a_window_over_half_the_map_is_the_whole_map(goal_col, whole):
    # 100 x 100 map, margin 30 around agent (50, 20) and goal (50, goal_col): rows 20..80, cols 0..goal_col+30,
    # 61 x 81 = 4941 cells (under half of 10000) for column 50, 61 x 83 = 5063 (over half) for column 52
    ob = open_map(100, 100)
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=30), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (50.5, 20.5), 0.0, np.array([[50, goal_col]]))
    assert out.window == ((0, 100, 0, 100) if whole else (20, 81, 0, goal_col + 31)) and pl.solves == 1


def test_obstacles_just_outside_the_window_dilate_into_it():
    """The window's traversible cells are the whole map's: obstacle cells 3 cells (the dilation) outside
    each side of the window still block its border cells, and the agent's forced-free block sits where the
    agent is, inside a window that starts at neither row 0 nor column 0."""
    ob = open_map(200, 200)
    win = (50, 120, 60, 130)
    for r, c in [(47, 80), (122, 100), (70, 57), (90, 132)]:  # 3 cells above, below, left and right of it
        ob[r, c] = 1
    ob[85, 97] = 1  # next to the agent at (85, 95): dilated over it, but the agent's block stays free
    for dilation in (3, 4):  # odd and even
        pl = FMMPlanner(PlannerConfig(dilation_cells=dilation, min_dilation_cells=1), ob.shape, 0.05, 10.0)
        whole = pl.traversible(ob, None, (85, 95))
        field, trav = pl._solve(ob, None, (85, 95), np.array([[100, 100]]), win)
        assert np.array_equal(trav, whole[50:120, 60:130])
        assert not trav[0, 20] and not trav[69, 40] and not trav[20, 0] and not trav[40, 69]  # the dilated borders
        assert trav[84 - 50 : 87 - 50, 94 - 60 : 97 - 60].all() and not trav[85 - 50, 98 - 60]
        assert field.shape == (70, 70) and field[100 - 50, 100 - 60] == 0


def test_disk_areas_by_hand():
    # x^2 + y^2 <= r^2 + r, counted row by row: r = 3 -> 7 + 2 * (7 + 5 + 3); r = 4 -> 9 + 2 * (9 + 9 + 7 + 5)
    assert disk(3).sum() == 37 and disk(4).sum() == 69
    assert disk(3)[0].tolist() == [0, 0, 1, 1, 1, 0, 0] and disk(4)[1].tolist() == [0, 1, 1, 1, 1, 1, 1, 1, 0]


def visited_cells(a, b):
    """The cells line_free samples, by its definition: 2 L + 1 points at even spacing from a to b, L the
    longer axis extent in cells (start + k * step, the last one exactly b), each rounded half to even."""
    L = max(abs(b[0] - a[0]), abs(b[1] - a[1]))
    n = 2 * L + 1
    out = {tuple(b)}
    for k in range(n - 1):
        out.add((round(a[0] + k * ((b[0] - a[0]) / (n - 1))), round(a[1] + k * ((b[1] - a[1]) / (n - 1)))))
    return out


def test_line_free_blocks_exactly_on_the_cells_it_samples():
    # by hand: (0, 0) -> (1, 3) samples t = k / 6, so (0, 2) at t = 1/2 (row 0.5 rounds to 0, column 1.5 to 2)
    assert visited_cells((0, 0), (1, 3)) == {(0, 0), (0, 1), (0, 2), (1, 2), (1, 3)}
    rng = np.random.default_rng(3)
    for _ in range(40):
        a = tuple(int(v) for v in rng.integers(0, 12, 2))
        b = tuple(int(v) for v in rng.integers(0, 12, 2))
        seen = visited_cells(a, b)
        for r in range(min(a[0], b[0]), max(a[0], b[0]) + 1):
            for c in range(min(a[1], b[1]), max(a[1], b[1]) + 1):
                trav = np.ones((12, 12), bool)
                trav[r, c] = False
                assert line_free(trav, a, b) == ((r, c) not in seen), (a, b, r, c)


def test_descent_stays_inside_the_field_at_its_borders():
    f = np.full((5, 6), 10.0)
    f[0, 2], f[1, 2], f[4, 2] = 5.0, 4.0, 0.0  # row 4 is row -1 seen from row 0: never a neighbour
    assert FMMPlanner._descend(f, 0, 2, 10) == [(0, 2), (1, 2)]
    f = np.full((5, 6), 10.0)
    f[2, 0], f[2, 1], f[2, 5] = 5.0, 4.0, 0.0  # column 5 is column -1 seen from column 0
    assert FMMPlanner._descend(f, 2, 0, 10) == [(2, 0), (2, 1)]
    f = np.full((5, 6), 10.0)
    f[2, 1], f[2, 0] = 3.0, 0.0  # descent into column 0
    assert FMMPlanner._descend(f, 2, 1, 10) == [(2, 1), (2, 0)]
    f = np.full((5, 6), 10.0)
    f[1, 3], f[0, 3] = 3.0, 0.0  # descent into row 0
    assert FMMPlanner._descend(f, 1, 3, 10) == [(1, 3), (0, 3)]
    f = np.full((5, 6), 10.0)
    f[3, 5], f[4, 5] = 3.0, 0.0  # along the last column and into the last row
    assert FMMPlanner._descend(f, 3, 5, 10) == [(3, 5), (4, 5)]
    f = np.full((5, 6), 10.0)
    f[2, 2] = np.inf  # no distance at the start: no path, even next to finite cells
    assert FMMPlanner._descend(f, 2, 2, 10) == [(2, 2)]
    f = np.arange(30, dtype=float).reshape(5, 6)
    assert len(FMMPlanner._descend(f, 4, 5, 3)) == 4  # at most max_len steps


def test_progress_of_a_cell_every_other_step_is_never_a_replan():
    # 0.6 cells a step: the agent's cell changes on 3 steps of 5, never twice in a row without progress
    ob = empty(80)
    pl = planner(shape=(80, 80), stuck_steps=2)
    for i in range(40):
        out = pl.plan(ob, (70.5 - 0.6 * i, 40.5), 0.0, np.array([[20, 40]]))
        pl.note_motion((70.5 - 0.6 * i, 40.5), 0.0, out.action, 0.25)
    assert pl.replans == 0 and pl.dilation == 3


def test_steady_progress_is_never_a_replan():
    """An agent that gains a cell per step towards a goal 40 cells away, forward steps all moving: no
    replan and the dilation kept, however many steps."""
    ob = empty(80)
    pl = planner(shape=(80, 80), stuck_steps=3)
    for i in range(30):
        out = pl.plan(ob, (70.5 - i, 40.5), 0.0, np.array([[30, 40]]))
        pl.note_motion((70.5 - i, 40.5), 0.0, out.action, 0.25)
    assert pl.replans == 0 and pl.dilation == 3


def test_a_non_square_map_grows_on_each_side_by_its_own_amounts():
    pl = FMMPlanner(PlannerConfig(), (60, 200), 0.05, 10.0)
    pl.collision[10, 150] = True
    pl.grow(8, 16, (76, 232))  # 8 rows on top and bottom, 16 columns on the left and right
    assert pl.shape == (76, 232) and pl.collision.shape == (76, 232)
    assert np.argwhere(pl.collision).tolist() == [[18, 166]]


def test_collisions_forgotten_in_an_inner_window_give_the_plan_without_them():
    """The re-plan after forgetting collisions reads the agent's cell in its own window, which here starts
    at neither row 0 nor column 0."""
    ob = open_map(400, 400)
    ob[200, 1:-1] = 1
    ob[200, 195:206] = 0  # one gap
    cfg = PlannerConfig(use_window=True, window_margin_cells=30, dilation_cells=1, min_dilation_cells=1)
    pl = FMMPlanner(cfg, ob.shape, 0.05, 10.0)
    pl.collision[198:203, 190:211] = True  # marks over the gap close every way
    agent, goal = (225.5, 213.5), np.array([[170, 200]])
    out = pl.plan(ob, agent, 0.3, goal)
    ref = FMMPlanner(cfg, ob.shape, 0.05, 10.0).plan(ob, agent, 0.3, goal)
    assert not pl.collision.any() and out.window[0] > 0 and out.window[2] > 0
    assert (out.action, out.short_term_goal, out.window) == (ref.action, ref.short_term_goal, ref.window)
    assert out.distance_cells == pytest.approx(ref.distance_cells, rel=1e-9)


def test_the_window_pad_reaches_the_map_border_when_the_window_is_near_it():
    # the window starts 2 rows and columns from the border wall, closer than the dilation pad (3 + 1)
    ob = open_map(120, 120)
    pl = FMMPlanner(PlannerConfig(), ob.shape, 0.05, 10.0)
    whole = pl.traversible(ob, None, (30, 30))
    _, trav = pl._solve(ob, None, (30, 30), np.array([[40, 40]]), (2, 60, 2, 60))
    assert np.array_equal(trav, whole[2:60, 2:60]) and not trav[0:2, :].any() and not trav[:, 0:2].any()
    # and obstacles 3 cells before a window that starts at column 5 and row 6
    ob[30, 2] = ob[3, 30] = 1
    ob[62, 40] = ob[40, 62] = 1  # and 3 cells past its far ends (row and column 60)
    whole = pl.traversible(ob, None, (30, 30))
    _, trav = pl._solve(ob, None, (30, 30), np.array([[40, 40]]), (6, 60, 5, 60))
    assert np.array_equal(trav, whole[6:60, 5:60]) and not trav[30 - 6, 0] and not trav[0, 30 - 5]
    assert not trav[59 - 6, 40 - 5] and not trav[40 - 6, 59 - 5]


@pytest.mark.parametrize("goal", [(30, 40), (30, 110), (45, 30), (110, 70), (95, 45), (150, 150), (60, 150)])
def test_the_short_term_goal_is_the_farthest_path_cell_within_a_step(goal):
    # open space: every descent cell is in line of sight, so the short-term goal is the farthest path cell
    # within step_size_cells (10) of the agent
    ob = open_map(200, 200)
    pl = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (80.5, 70.5), 0.0, np.array([goal]))
    path = pl.path(out, (80.5, 70.5))
    inside = [tuple(p) for p in path[1:] if (p[0] - 80) ** 2 + (p[1] - 70) ** 2 <= 100]
    first_out = next(i for i, p in enumerate(path[1:]) if (p[0] - 80) ** 2 + (p[1] - 70) ** 2 > 100)
    assert out.short_term_goal == inside[first_out - 1] == inside[-1]


def test_a_goal_three_quarter_turns_to_the_left_is_a_quarter_turn_to_the_right():
    # facing +Z (yaw -pi, the canonical end of [-pi, pi)); the goal lies towards -X, which is on the right
    ob = empty(80)
    out = planner(shape=(80, 80), use_window=False).plan(ob, (40.5, 40.5), -math.pi, np.array([[40, 20]]))
    assert out.short_term_goal == (40, 30) and out.action == RIGHT


def test_collision_strips_stop_at_every_edge():
    pl = planner(shape=(60, 80))
    pl.note_motion((57.0, 30.0), math.pi, FORWARD, 0.0)  # facing +Z at the bottom: rows 59, 60, 61 ahead
    assert pl.collision[59].any() and pl.collision.sum() == 3  # only row 59 is in the map
    pl.reset()
    pl.note_motion((2.0, 30.0), 0.0, FORWARD, 0.0)  # facing -Z at the top: rows 0, -1, -2
    assert pl.collision[0].any() and pl.collision.sum() == 3 and not pl.collision[-1].any()
    pl.reset()
    pl.note_motion((30.0, 77.0), -math.pi / 2, FORWARD, 0.0)  # facing +X at the right: columns 79, 80, 81
    assert pl.collision[:, 79].any() and pl.collision.sum() == 3
    pl = planner()
    pl.note_motion((30.0, 3.0), math.pi / 2, FORWARD, 0.0)  # facing -X at the left: columns 1, 0, -1
    assert pl.collision[:, 0].any() and pl.collision[:, 1].any() and not pl.collision[:, -1].any()
    assert pl.collision.sum() == 6


def test_growing_a_small_map_to_more_than_twice_its_size():
    pl = FMMPlanner(PlannerConfig(), (10, 12), 0.05, 10.0)
    pl.collision[0, 0] = True
    pl.grow(10, 11, (30, 36))
    assert pl.collision.shape == (30, 36) and np.argwhere(pl.collision).tolist() == [[10, 11]]


def test_standing_on_the_goal_cell_goes_forward():
    # the short-term goal is the agent's own cell, at its centre: no turn (atan2(-0, -0) would say -pi)
    for yaw in (0.0, 1.0, -2.0):
        out = planner(use_window=False).plan(empty(), (30.5, 30.5), yaw, np.array([[30, 30]]))
        assert out.reachable and out.distance_cells == 0 and out.short_term_goal == (30, 30)
        assert out.action == FORWARD


@pytest.mark.parametrize("goal,expect", [((30, 29), LEFT), ((30, 31), RIGHT), ((31, 30), RIGHT)])
def test_a_goal_in_the_next_cell_to_the_side_or_behind_is_turned_to(goal, expect):
    # facing -Z (up the rows): the next cell on the left, on the right, and behind (+-180 wraps to -180: right)
    out = planner(use_window=False).plan(np.zeros((60, 60), np.float32), (30.5, 30.5), 0.0, np.array([goal]))
    assert out.short_term_goal == goal and out.action == expect


def test_goals_on_the_first_and_last_rows_and_columns_are_kept():
    ob = np.zeros((60, 60), np.float32)  # no border walls
    for goal in ([30, 0], [0, 30], [59, 30], [30, 59], [0, 0]):
        out = planner(use_window=False).plan(ob, (30.5, 30.5), 0.0, np.array([goal]))
        assert out.reachable, goal


def test_an_unreachable_new_goal_counts_stuck_steps_from_zero():
    ob = empty()
    ob[:, 30] = 1  # a wall with no opening
    pl = planner(stuck_steps=2)
    pl.note_motion((30.0, 10.0), 0.0, FORWARD, 0.25)
    pl.plan(ob, (30.5, 10.5), 0.0, np.array([[30, 50]]))
    assert pl.replans == 0  # one forward step without progress
    pl.note_motion((30.0, 10.0), 0.0, FORWARD, 0.25)
    pl.plan(ob, (30.5, 10.5), 0.0, np.array([[30, 50]]))
    assert pl.replans == 1  # two
    fresh = planner(stuck_steps=2)  # a first plan with no step before it is no stuck step
    fresh.plan(ob, (30.5, 10.5), 0.0, np.array([[30, 50]]))
    fresh.note_motion((30.0, 10.0), 0.0, FORWARD, 0.25)
    fresh.plan(ob, (30.5, 10.5), 0.0, np.array([[30, 50]]))
    assert fresh.replans == 0


def test_a_detour_just_over_two_margins_is_solved_again():
    # the whole-map distance is 58.05 cells, just over 2 m - 2 = 58 for m = 30
    ob = open_map(200, 200)
    ob[100, 1:-1] = 1
    ob[100, 72:82] = 0
    d = FMMPlanner(PlannerConfig(use_window=False), ob.shape, 0.05, 10.0).plan(
        ob, (89.5, 50.5), 0.0, np.array([[110, 50]])
    )
    assert 58 < d.distance_cells < 58.1
    pl = FMMPlanner(PlannerConfig(use_window=True, window_margin_cells=30), ob.shape, 0.05, 10.0)
    out = pl.plan(ob, (89.5, 50.5), 0.0, np.array([[110, 50]]))
    assert pl.solves == 2 and out.distance_cells == pytest.approx(d.distance_cells, rel=1e-9)


def test_planner_config_is_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        PlannerConfig().dilation_cells = 1


def _bfs_reachable(trav: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """4-connected flood fill (the reference for the planner's reachable set)."""
    seen = np.zeros_like(trav)
    stack = [start]
    while stack:
        r, c = stack.pop()
        if not (0 <= r < trav.shape[0] and 0 <= c < trav.shape[1]) or seen[r, c] or not trav[r, c]:
            continue
        seen[r, c] = True
        stack += [(r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)]
    return seen


def test_an_unreachable_goal_is_approached_to_the_nearest_reachable_cell():
    """A goal sealed in a box: the plan says unreachable but heads for the reachable cell nearest to the
    goal (a flood fill's reference); arrived there it turns in place; with the option off it only turns."""
    ob = empty(60)
    ob[33:48, 28:49] = 1
    ob[36:45, 31:46] = 0  # a closed box with walls 3 cells thick (the agent's forced-free block cannot bridge it)
    goal = np.array([[40, 38]])
    pl = planner(approach_unreachable=True, probe_cells=0)  # the approach alone (no probe at the nearest cell)
    cell = (10.5, 10.5)
    trav = pl.traversible(ob, None, (10, 10))
    reach = _bfs_reachable(trav, (10, 10))
    rr, cc = np.nonzero(reach)
    best = np.hypot(rr - 40, cc - 38).min()
    for _ in range(40):
        out = pl.plan(ob, cell, 0.0, goal)
        assert not out.reachable and math.isinf(out.distance_cells)
        if out.short_term_goal == (int(cell[0]), int(cell[1])):
            break
        cell = (out.short_term_goal[0] + 0.5, out.short_term_goal[1] + 0.5)
    assert math.hypot(int(cell[0]) - 40, int(cell[1]) - 38) <= best + 1.5
    assert out.action == LEFT and out.nearest  # nothing nearer: turn in place
    first = planner(approach_unreachable=True, probe_cells=0).plan(ob, (10.5, 10.5), 0.0, goal)
    assert not first.nearest  # far from the box: a nearer cell to head for
    off = planner(approach_unreachable=False).plan(ob, (10.5, 10.5), 0.0, goal)
    assert off.action == LEFT and off.short_term_goal == (10, 10) and not off.reachable and not off.nearest


def test_a_collision_names_the_cell_straight_ahead():
    pl = planner()
    assert pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.05) == (28, 30)  # two cells up the rows
    assert pl.note_motion((30.0, 30.0), math.pi / 2, FORWARD, 0.05) == (30, 28)  # facing -X
    assert pl.note_motion((30.0, 30.0), 0.0, FORWARD, 0.25) is None
    assert pl.note_motion((30.0, 30.0), 0.0, LEFT, 0.0) is None


def _bearing_yaw(stg, cell):
    """The yaw that faces map cell ``stg`` (its centre) from the fractional ``cell`` (forward is -row at yaw 0)."""
    dr, dc = stg[0] + 0.5 - cell[0], stg[1] + 0.5 - cell[1]
    return math.atan2(-dc, -dr)


def test_no_reverse_turn_goes_forward_instead_of_undoing_the_last_turn():
    """Heading 7 degrees off the short-term goal (over the 5.5 degree threshold, under one 10 degree turn):
    the plain planner turns LEFT; with ``no_reverse_turn`` it goes FORWARD when its last action was RIGHT
    (a turn back), still turns LEFT after a LEFT or a FORWARD, and turns at 12 degrees whatever came before."""
    cell, goal = (50.5, 30.5), np.array([[10, 24]])
    stg = planner().plan(empty(), cell, 0.0, goal).short_term_goal
    want = _bearing_yaw(stg, cell)
    for err_deg, last, option, expect in (
        (7, RIGHT, True, FORWARD),
        (7, RIGHT, False, LEFT),
        (7, LEFT, True, LEFT),
        (7, FORWARD, True, LEFT),
        (7, None, True, LEFT),
        (12, RIGHT, True, LEFT),
        (-7, LEFT, True, FORWARD),
        (-7, RIGHT, True, RIGHT),
    ):
        pl = planner(no_reverse_turn=option)
        if last is not None:
            pl.note_motion(cell, 0.0, last, 0.25)
        out = pl.plan(empty(), cell, want - math.radians(err_deg), goal)
        assert out.short_term_goal == stg
        assert out.action == expect, (err_deg, last, option)


def _sealed_box():
    ob = empty(60)
    ob[33:48, 28:49] = 1
    ob[36:45, 31:46] = 0  # a closed box with walls 3 cells thick around the goal
    return ob, np.array([[40, 38]])


def test_keep_collisions_unreachable_keeps_marks_that_do_not_close_the_way():
    """A goal the map seals off: forgetting the collision cells does not open it, so with
    ``keep_collisions_unreachable`` they stay; without it every such plan forgets them."""
    ob, goal = _sealed_box()
    for keep in (True, False):
        pl = planner(keep_collisions_unreachable=keep, probe_cells=0)  # (a probe keeps them in any case)
        pl.collision[5:8, 5:20] = True
        out = pl.plan(ob, (10.5, 10.5), 0.0, goal)
        assert not out.reachable
        assert pl.collision[5:8, 5:20].all() == keep and pl.collision.any() == keep
    pl = planner(keep_collisions_unreachable=True)  # marks that do close the way are still forgotten
    ob2 = empty()
    ob2[30, 1:-1] = 1
    ob2[30, 25:35] = 0
    pl.collision[28:33, 24:36] = True
    assert pl.plan(ob2, (50.5, 30.5), 0.0, np.array([[10, 30]])).reachable and not pl.collision.any()


def _room_with_goal_outside():
    """A closed room (rows 20-40, cols 10-50, walls 2 cells thick) and a goal 8 cells past its top wall."""
    ob = np.zeros((80, 60), np.float32)
    ob[18:20, 8:52] = ob[40:42, 8:52] = 1
    ob[18:42, 8:10] = ob[18:42, 50:52] = 1
    return ob, np.array([[10, 30]])


def test_probe_walks_into_what_seals_off_the_goal_from_the_nearest_cell():
    """Standing at the room's cell nearest to a goal outside it (the approach finds none nearer), the plain
    planner turns in place; with ``probe_cells`` covering the wall it plans through it (``probing``, still
    unreachable) and heads for the goal; a wall beyond ``probe_cells`` keeps it turning. The probe keeps the
    collision cells (a real wall, once bumped, closes that way)."""
    ob, goal = _room_with_goal_outside()
    cell = (23.5, 30.5)  # the first row clear of the top wall's dilation
    plain = planner((80, 60), dilation_cells=3, probe_cells=0).plan(ob, cell, 0.0, goal)
    assert not plain.reachable and plain.action == LEFT and not plain.probing and plain.nearest
    pl = planner((80, 60), dilation_cells=3, probe_cells=10)
    out = pl.plan(ob, cell, 0.0, goal)
    assert not out.reachable and out.probing and out.nearest and math.isinf(out.distance_cells) and pl.probes == 1
    assert out.short_term_goal[0] < 23 and abs(out.short_term_goal[1] - 30) <= 1  # straight up, at the wall
    assert out.action == FORWARD
    far = planner((80, 60), dilation_cells=3, probe_cells=3).plan(ob, cell, 0.0, goal)  # the wall is 4-5 cells away
    assert far.action == LEFT and not far.probing
    pl = planner((80, 60), dilation_cells=3, probe_cells=10)
    pl.collision[17:22, 25:36] = True  # bumped into the wall ahead: marks the probe cannot clear
    pl.collision[15:17, 8:52] = True
    sealed = pl.plan(ob, cell, 0.0, goal)
    assert not sealed.probing and pl.collision.any()
