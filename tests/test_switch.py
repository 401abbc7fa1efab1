"""The explore -> seek switch, the v-weighted fusion with its gate, the latch with hysteresis, the STOP rule
and the fall-backs, on scripted estimates (no simulator: an empty map and a pose that the test sets)."""

import math

import numpy as np
import pytest

from ans_debit.agent.config import AgentConfig, SwitchConfig
from ans_debit.agent.goal_switch import Mode, goal_point_from_t
from ans_debit.agent.navigator import ANSAgent
from mapping.frames import Pose2D
from perception.types import RPEV
from planning.fmm import LEFT, RIGHT, STOP

T = 0.5


def make(**switch):
    """The paper's agent (STOP on arrival, no look) unless ``switch`` says otherwise: these tests are its rules."""
    switch = {"confirm_stop": False, **switch}
    agent = ANSAgent(
        AgentConfig(mapper="depth", pose="odometry", perception="none", switch=SwitchConfig(threshold=T, **switch))
    )
    agent.reset(0)
    return agent


def est(fwd, right=0.0, v=0.9):
    return RPEV(np.array([right, 0.0, fwd]), np.eye(3), v)


P0 = Pose2D(0.0, 0.0, 0.0)


def test_goal_point_is_forward_and_right_of_the_pose():
    # yaw 0 faces -Z, right is +X
    assert goal_point_from_t(Pose2D(1.0, 1.0, 0.0), np.array([1.0, 0.3, 2.0])) == pytest.approx((2.0, -1.0))
    # facing -X (yaw +90): forward is -X, right is -Z
    assert goal_point_from_t(Pose2D(0.0, 0.0, math.pi / 2), np.array([0.5, 0.0, 1.0])) == pytest.approx((-1.0, -0.5))
    # facing +Z (yaw 180): forward +Z, right -X
    assert goal_point_from_t(Pose2D(0.0, 0.0, math.pi), np.array([2.0, 0.0, 3.0])) == pytest.approx((-2.0, 3.0))


def test_first_estimate_above_t_switches_and_is_recorded():
    a = make()
    a.goal.switch(P0, est(2.0, v=T))  # v == T is not above T
    assert a.mode == Mode.EXPLORE and a.fused is None and a.since_support == 1
    a.step_i = 7
    a.goal.switch(P0, est(2.0, v=T + 0.01))
    assert a.mode == Mode.SEEK and a.switch_step == 7 and a.since_support == 0
    assert np.allclose(a.fused, [0.0, -2.0]) and a.fused_w == pytest.approx(T + 0.01)


def test_fusion_is_v_weighted_and_gates_outliers():
    a = make(gate_m=1.5)
    a.goal.switch(P0, est(2.0, v=0.6))
    a.goal.switch(P0, est(3.0, v=0.9))  # 1 m away: within the gate, full weight
    expect = (0.6 * -2.0 + 0.9 * -3.0) / 1.5
    assert np.allclose(a.fused, [0.0, expect]) and a.fused_w == pytest.approx(1.5)
    a.goal.switch(P0, est(9.0, v=1.0))  # far outlier: a tenth of its weight
    expect2 = (expect * 1.5 + -9.0 * 0.1) / 1.6
    assert np.allclose(a.fused, [0.0, expect2]) and a.fused_w == pytest.approx(1.6)


def test_the_latch_keeps_fusing_above_release_ratio_times_t():
    a = make(release_ratio=0.8)
    a.goal.switch(P0, est(2.0, v=0.9))
    a.goal.switch(P0, est(2.0, right=1.0, v=0.45))  # 0.45 > 0.8 * 0.5 = 0.4: still fused
    assert a.fused_w == pytest.approx(1.35) and a.since_support == 0 and a.mode == Mode.SEEK
    a.goal.switch(P0, est(2.0, right=1.0, v=0.39))  # below the release level: not fused
    assert a.fused_w == pytest.approx(1.35) and a.since_support == 1 and a.mode == Mode.SEEK
    a.mode = Mode.EXPLORE  # once exploring again, only v > T switches
    a.goal.switch(P0, est(2.0, v=0.45))
    assert a.mode == Mode.EXPLORE and a.since_support == 2


def test_a_zero_visibility_estimate_above_a_zero_threshold_has_a_floor_weight():
    a = ANSAgent(AgentConfig(mapper="depth", pose="odometry", perception="none", switch=SwitchConfig(threshold=0.0)))
    a.reset(0)
    a.goal.switch(P0, est(2.0, v=1e-6))
    assert a.mode == Mode.SEEK and a.fused_w == pytest.approx(1e-3)


def _seek_at(a, pose):
    a.map.mark_agent(pose)
    return a.goal.seek(pose, a._cell(pose))


def test_stop_when_the_fused_goal_is_reached():
    a = make(stop_distance_m=0.35)
    a.goal.switch(P0, est(0.3))  # 0.3 m ahead: the planner distance is below 0.35 m
    assert _seek_at(a, P0) == STOP and a.mode == Mode.STOP
    b = make(stop_distance_m=0.35)
    b.goal.switch(P0, est(2.0))
    action = _seek_at(b, P0)
    assert action != STOP and b.mode == Mode.SEEK and b.last_plan.reachable
    assert b.last_plan.distance_cells * 0.05 == pytest.approx(2.0, abs=0.2)


def test_by_default_the_agent_looks_before_it_stops():
    a = ANSAgent(AgentConfig(mapper="depth", pose="odometry", perception="none", switch=SwitchConfig(threshold=T)))
    a.reset(0)
    a.goal.switch(P0, est(0.3))  # arrived, as in the test above: the default agent looks instead of stopping,
    # and with no detector view to confirm the goal it rejects the place and explores again
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE and len(a.belief.rejected_points) == 1


@pytest.mark.parametrize("keep", [0, 50])
def test_a_rejected_place_hides_its_sightings_for_reject_for_steps_then_switches_again(keep):
    """The look rejects the place it arrived at (no view confirms): sightings of it no longer switch the agent,
    for ``reject_for_steps`` steps (0: for the rest of the episode); a place elsewhere still does."""
    a = make(confirm_stop=True, reject_for_steps=keep)
    a.goal.switch(P0, est(0.3))
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE and a.goal.rejected_steps == [a.step_i]
    a.step_i += 49
    a.goal.switch(P0, est(0.4))  # within reject_radius_m of it: hidden
    assert a.mode == Mode.EXPLORE
    a.step_i += 1
    a.goal.switch(P0, est(0.4))  # 50 steps on: hidden only for good
    assert a.mode == (Mode.EXPLORE if keep == 0 else Mode.SEEK)
    b = make(confirm_stop=True, reject_for_steps=keep)
    b.goal.switch(P0, est(0.3))
    _seek_at(b, P0)
    b.goal.switch(P0, est(2.5))  # 2.2 m from the rejected place: seen at once
    assert b.mode == Mode.SEEK


def _look_with(votes: int, v: float, dist: float, turns: int = 6):
    """Arrived at an estimate 0.3 m ahead whose goal camera faces the other way (the look turns ``turns`` times
    before it judges), every view of the look placing the goal ``dist`` ahead with ``v``: the actions."""
    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_votes=votes,
             confirm_max_turns=turns, confirm_max_refines=0)  # fmt: skip
    behind = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])  # the goal camera turned half a turn
    a.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), behind, 0.9))
    a.last_rpev = est(dist, v=v)
    actions = []
    while len(actions) < 20:
        actions.append(_seek_at(a, P0))
        if actions[-1] in (STOP, None):
            break
    return a, actions


def test_with_confirm_votes_views_just_under_t_of_a_near_goal_confirm_the_stop():
    """A detector out of its world sees the goal it stands at just under T, view after view: with
    ``confirm_votes`` 3 the third view of the look that places it within the confirm distance with
    v >= release_ratio x T (0.8 x 0.5 = 0.4) STOPs; without votes, with views under 0.4, or with views that
    place the goal beyond the confirm distance, the place is rejected as before."""
    a, acts = _look_with(3, 0.45, 0.5)
    assert acts == [LEFT, LEFT, STOP] or acts == [RIGHT, RIGHT, STOP], acts
    assert a.mode == Mode.STOP and a.rejections == 0
    for votes, v, dist in ((0, 0.45, 0.5), (3, 0.39, 0.5), (3, 0.45, 1.2)):
        b, acts = _look_with(votes, v, dist)
        assert acts[-1] is None and len(acts) == 7 and b.rejections == 1 and b.mode == Mode.EXPLORE, (votes, v, dist)
    c, acts = _look_with(3, 0.45, 0.5, turns=1)  # the look judged after one turn: two votes are not three
    assert acts[-1] is None and c.rejections == 1


def test_an_unreachable_goal_falls_back_to_exploring_after_n_plans():
    a = make(unreachable_steps=3)
    a.goal.switch(P0, est(2.0))
    gr, gc = a.map.spec.world_to_cell(0.0, -2.0)
    a.map.data[0, gr - 8 : gr + 9, gc - 8 : gc + 9] = 1.0  # a box of obstacles around the goal
    a.map.data[0, gr - 3 : gr + 4, gc - 3 : gc + 4] = 0.0
    for k in range(2):
        assert _seek_at(a, P0) is not None and a.mode == Mode.SEEK and a.unreachable == k + 1
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE and a.fused is None and a.unreachable == 0


def test_a_stale_estimate_near_the_agent_falls_back():
    a = make(stale_steps=5, stale_radius_m=1.0, stop_distance_m=0.1)
    a.goal.switch(P0, est(0.8))
    a.since_support = 5
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE  # 0.8 m away and unsupported for 5 steps
    b = make(stale_steps=5, stale_radius_m=1.0, stop_distance_m=0.1)
    b.goal.switch(P0, est(1.6))
    b.since_support = 5
    assert _seek_at(b, P0) is not None and b.mode == Mode.SEEK  # farther than the stale radius: keep going
    c = make(stale_steps=5, stale_radius_m=1.0, stop_distance_m=0.1)
    c.goal.switch(P0, est(0.8))
    c.since_support = 4
    assert _seek_at(c, P0) is not None and c.mode == Mode.SEEK  # not stale yet
    d = make(stale_steps=5, stale_radius_m=1.0, stop_distance_m=0.1)
    d.goal.switch(P0, est(0.8))
    d.since_support = 9  # unsupported for longer than stale_steps (while it was still far, say)
    assert _seek_at(d, P0) is None and d.mode == Mode.EXPLORE
    e = make(stale_steps=5, stale_radius_m=1.0, stop_distance_m=0.1)
    e.goal.switch(P0, est(1.0))
    e.since_support = 5
    assert _seek_at(e, P0) is not None and e.mode == Mode.SEEK  # exactly at the stale radius: not inside it


def test_act_spins_first_then_seeks_with_scripted_estimates():
    a = make()
    seq = iter([est(2.0, v=0.1)] * 3 + [est(2.0, v=0.9)] * 50)

    class Scripted:
        def reset(self, goal):
            pass

        def __call__(self, obs):
            return next(seq)

    a.perception = Scripted()
    obs = {
        "rgb": np.zeros((112, 112, 3), np.uint8),
        "imagegoal": np.zeros((112, 112, 3), np.uint8),
        "pose": np.zeros(3, np.float32),
        "depth": np.zeros((112, 112), np.float32),
    }
    actions = [a.act(obs) for _ in range(5)]
    assert actions[:3] == [2, 2, 2] and a.switch_step == 3 and a.mode == Mode.SEEK
    assert a.step_i == 5 and len(a.trajectory) == 5


def test_goal_cells_are_a_disk_centred_on_the_fused_point():
    a = make()
    k = a.config.planner.goal_radius_cells
    for xz in [(0.0, -2.0), (1.3, 0.45), (-0.7, 2.2)]:
        r, c = a.map.spec.world_to_cell(*xz)
        cells = a.goal.goal_cells(xz)
        assert cells.mean(0).tolist() == [r, c]  # symmetric about the point's cell
        assert (np.abs(cells - [r, c]) <= k).all() and [r, c] in cells.tolist()
        assert len(cells) == int(((np.arange(-k, k + 1)[:, None] ** 2 + np.arange(-k, k + 1) ** 2) <= k * k + k).sum())


@pytest.mark.parametrize("ahead,stops", [(0.45, True), (0.5, False), (0.55, False), (0.8, False)])
def test_a_reachable_goal_behind_a_wall_stops_only_within_half_the_stop_distance(ahead, stops):
    # stop_distance_m 1.0: the straight-line rule for a reachable goal is 0.5 * 1.0 = 0.5 m; a wall 81 cells
    # wide between the agent and the goal makes the path much longer than 1 m
    a = make(stop_distance_m=1.0)
    pose = Pose2D(0.5, 1.5, 0.0)  # off the origin, so that x and z both enter the distance
    a.goal.switch(pose, est(ahead))
    ar, ac = a.map.spec.world_to_cell(pose.x, pose.z)
    a.map.data[0, ar - 5 : ar - 3, ac - 40 : ac + 41] = 1.0
    action = _seek_at(a, pose)
    assert a.last_plan.reachable and a.last_plan.distance_cells * 0.05 > 1.5
    assert (action == STOP) == stops and (a.mode == Mode.STOP) == stops


@pytest.mark.parametrize("ahead,stops", [(0.36, True), (0.41, False)])
def test_an_unreachable_goal_stops_within_the_stop_distance(ahead, stops):
    a = make(stop_distance_m=0.4, unreachable_steps=100)
    pose = Pose2D(-1.0, 0.7, 0.0)
    a.goal.switch(pose, est(ahead))
    gr, gc = a.map.spec.world_to_cell(*a.fused)
    a.map.data[0, gr - 2 : gr + 3, gc - 2 : gc + 3] = 1.0  # the goal inside an obstacle: unreachable
    action = _seek_at(a, pose)
    assert not a.last_plan.reachable
    assert (action == STOP) == stops


def test_after_a_fall_back_new_estimates_fuse_from_scratch():
    a = make(unreachable_steps=1)
    a.goal.switch(P0, est(2.0))
    gr, gc = a.map.spec.world_to_cell(0.0, -2.0)
    a.map.data[0, gr - 8 : gr + 9, gc - 8 : gc + 9] = 1.0
    a.map.data[0, gr - 3 : gr + 4, gc - 3 : gc + 4] = 0.0
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE and a.fused_w == 0.0
    a.goal.switch(P0, est(1.0, right=1.0, v=0.8))
    a.goal.switch(P0, est(1.0, right=2.0, v=0.6))
    assert a.fused_w == pytest.approx(1.4) and np.allclose(a.fused, [(0.8 * 1.0 + 0.6 * 2.0) / 1.4, -1.0])


def test_an_estimate_exactly_at_the_gate_keeps_its_weight():
    a = make(gate_m=1.0)
    a.goal.switch(P0, est(2.0, v=0.5 + 0.25))
    a.goal.switch(P0, est(3.0, v=0.5 + 0.25))  # exactly 1.0 m from the fused point: not beyond the gate
    assert a.fused_w == pytest.approx(1.5)


def test_the_unreachable_count_restarts_after_a_reachable_plan():
    a = make(unreachable_steps=3)
    a.goal.switch(P0, est(2.0))
    assert _seek_at(a, P0) is not None and a.unreachable == 0  # reachable
    gr, gc = a.map.spec.world_to_cell(0.0, -2.0)
    a.map.data[0, gr - 8 : gr + 9, gc - 8 : gc + 9] = 1.0  # now boxed in
    a.map.data[0, gr - 3 : gr + 4, gc - 3 : gc + 4] = 0.0
    for k in range(2):
        assert _seek_at(a, P0) is not None and a.unreachable == k + 1
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE  # the third unreachable plan in a row


def test_seeking_passes_the_visited_cells_to_the_planner():
    """A wall whose dilation closes its one-cell gap: the goal beyond is reachable only through cells the
    agent has visited (forced free)."""
    a = make()
    a.goal.switch(P0, est(2.0))
    r, c = a.map.spec.world_to_cell(0.0, -1.0)
    a.map.data[0, r, :] = 1.0
    a.map.data[0, r, c] = 0.0
    a.map.data[3, r - 6 : r + 7, c] = 1.0  # the agent walked through the gap
    _seek_at(a, P0)
    assert a.last_plan.reachable
    a.map.data[3, r - 6 : r + 7, c] = 0.0
    _seek_at(a, P0)
    assert not a.last_plan.reachable


def test_approach_plans_that_get_on_do_not_count_as_unreachable_up_to_their_budget():
    """Unreachable plans that probe (``PlannerOutput.probing``) or bring the agent nearer to the target than it
    has been leave the unreachable count alone for ``approach_max_steps`` plans of the episode; standing still,
    or once the budget is spent, they count and the seek gives up as before; with the budget 0 (the default)
    every one counts."""
    from planning.fmm import FORWARD, PlannerOutput

    probing = PlannerOutput(FORWARD, (0, 0), math.inf, False, np.zeros((1, 1)), (0, 1, 0, 1), True)
    a = make(unreachable_steps=3, approach_max_steps=4, probe_max_steps=0)
    a.goal.switch(P0, est(2.0))
    a._plan = lambda cell, yaw, goal_cells: probing
    for k in range(4):
        assert _seek_at(a, P0) == FORWARD and a.unreachable == 0 and a.goal.probed == k + 1
    assert _seek_at(a, P0) == FORWARD and a.unreachable == 1  # the budget spent: counted
    assert _seek_at(a, P0) == FORWARD and a.unreachable == 2
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE
    plain = probing._replace(probing=False)
    b = make(unreachable_steps=3, approach_max_steps=10, probe_max_steps=0)
    b.goal.switch(P0, est(2.0))
    b._plan = lambda cell, yaw, goal_cells: plain
    assert _seek_at(b, P0) == FORWARD and b.unreachable == 0 and b.goal.probed == 1  # the first: nearer than inf
    for k in range(2):  # standing still: no nearer
        assert _seek_at(b, P0) == FORWARD and b.unreachable == k + 1
    for z in (-0.1, -0.2):  # walking towards the target at (0, -2): nearer each time
        assert _seek_at(b, Pose2D(0.0, z, 0.0)) == FORWARD and b.unreachable == 2
    assert _seek_at(b, Pose2D(0.0, -0.22, 0.0)) is None and b.mode == Mode.EXPLORE  # 2 cm: not on
    c = make(unreachable_steps=3, probe_max_steps=0)  # the default budget 0: counted at once
    c.goal.switch(P0, est(2.0))
    c._plan = lambda cell, yaw, goal_cells: probing
    assert _seek_at(c, P0) == FORWARD and c.unreachable == 1 and c.goal.probed == 0


def test_probing_plans_do_not_count_as_unreachable_up_to_their_own_budget():
    """Unreachable plans that probe leave the unreachable count alone for ``probe_max_steps`` plans of the
    episode (across seeks: the budget is the episode's), then count; a plain unreachable plan counts at once;
    with the budget 0 a probing plan counts too."""
    from planning.fmm import FORWARD, PlannerOutput

    probing = PlannerOutput(FORWARD, (0, 0), math.inf, False, np.zeros((1, 1)), (0, 1, 0, 1), True)
    a = make(unreachable_steps=3, probe_max_steps=3)
    a.goal.switch(P0, est(2.0))
    a._plan = lambda cell, yaw, goal_cells: probing
    for k in range(3):
        assert _seek_at(a, P0) == FORWARD and a.unreachable == 0 and a.goal.probe_plans == k + 1
    assert _seek_at(a, P0) == FORWARD and a.unreachable == 1  # spent: counted
    assert a.goal.probed == 0  # (approach_max_steps 0: its own counter untouched)
    assert _seek_at(a, P0) == FORWARD and a.unreachable == 2
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE  # given up
    a.goal.switch(P0, est(1.5))  # a new seek in the same episode: the budget is not renewed
    assert _seek_at(a, P0) == FORWARD and a.unreachable == 1 and a.goal.probe_plans == 3
    b = make(unreachable_steps=3, probe_max_steps=3)
    b.goal.switch(P0, est(2.0))
    b._plan = lambda cell, yaw, goal_cells: probing._replace(probing=False)
    assert _seek_at(b, P0) == FORWARD and b.unreachable == 1 and b.goal.probe_plans == 0
    c = make(unreachable_steps=3, probe_max_steps=0)
    c.goal.switch(P0, est(2.0))
    c._plan = lambda cell, yaw, goal_cells: probing
    assert _seek_at(c, P0) == FORWARD and c.unreachable == 1


def test_reach_nearest_m_looks_where_the_map_lets_it_come_no_nearer():
    """A target the map cuts off, the planner finding no nearer cell (``nearest``): within ``reach_nearest_m``
    it counts as reached (the paper's agent STOPs); farther, without the flag, or with the option off, not."""
    from planning.fmm import PlannerOutput

    at = PlannerOutput(LEFT, (0, 0), math.inf, False, np.zeros((1, 1)), (0, 1, 0, 1), False, True)
    for fwd, nearest, option, stops in ((0.8, True, 1.0, True), (1.2, True, 1.0, False), (0.8, False, 1.0, False),
                                        (0.8, True, None, False)):  # fmt: skip
        a = make(reach_nearest_m=option)
        a.goal.switch(P0, est(fwd))
        out = at._replace(nearest=nearest)
        a._plan = lambda cell, yaw, goal_cells, o=out: o
        assert (_seek_at(a, P0) == STOP) == stops, (fwd, nearest, option)


class _Verifier:
    """A detector with a look-before-STOP verifier (``agent.debit.verify_checkpoint``): ``verify`` returns the
    scripted view and counts its calls."""

    verifier = object()

    def __init__(self, view: RPEV):
        self.view, self.calls = view, 0

    def verify(self, obs):
        self.calls += 1
        return self.view


@pytest.mark.parametrize("verifier_v", [None, 0.2, 0.9])
def test_with_a_verifier_the_look_judges_the_place_by_the_verifiers_view(verifier_v):
    """Arrived at a place 0.3 m ahead whose every view the detector itself sees with v = 0.9 (it would STOP):
    a verifier that sees the goal there (0.9) STOPs as before, one that does not (0.2) rejects the place and
    explores on; without one the detector's view decides. The verifier runs once a step, only in the look."""
    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_max_refines=0)
    fake = None if verifier_v is None else _Verifier(est(0.3, v=verifier_v))
    if fake is not None:
        a.perception = fake
    a._obs = {"rgb": np.zeros((4, 4, 3), np.uint8)}
    a.goal.switch(P0, est(0.3))
    a.last_rpev = est(0.3, v=0.9)
    action = _seek_at(a, P0)
    if verifier_v == 0.2:
        assert action is None and a.mode == Mode.EXPLORE and a.rejections == 1
    else:
        assert action == STOP and a.mode == Mode.STOP and a.rejections == 0
    if fake is not None:
        assert fake.calls == 1 and a.look_rpev() is fake.view and fake.calls == 1  # (cached for the step)
        assert list(a.look_rpevs) == [a.step_i]
    else:
        assert a.look_rpev() is a.last_rpev and a.look_rpevs == {}


def test_the_verifier_does_not_run_outside_the_look():
    """Exploring and seeking read the detector alone: the verifier is not asked while the agent walks."""
    a = make(confirm_stop=True, stop_distance_m=0.35)
    fake = a.perception = _Verifier(est(0.3, v=0.2))
    a._obs = {"rgb": np.zeros((4, 4, 3), np.uint8)}
    a.goal.switch(P0, est(2.0))
    assert _seek_at(a, P0) not in (STOP, None) and a.mode == Mode.SEEK and fake.calls == 0


@pytest.mark.parametrize(("own_v", "verifier_v", "stops"), [(0.9, 0.2, True), (0.2, 0.9, True), (0.2, 0.3, False)])
def test_with_verify_rule_either_a_view_either_encoder_sees_the_goal_in_confirms(own_v, verifier_v, stops):
    """``agent.debit.verify_rule=either``: the look reads, view by view, the prediction of the two encoders with
    the higher v, so a place that either sees the goal at (v > T within the confirm distance) is confirmed."""
    from dataclasses import replace

    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_max_refines=0)
    a.config = replace(a.config, debit=replace(a.config.debit, verify_rule="either"))
    fake = a.perception = _Verifier(est(0.3, v=verifier_v))
    a._obs = {"rgb": np.zeros((4, 4, 3), np.uint8)}
    a.goal.switch(P0, est(0.3))
    a.last_rpev = est(0.3, v=own_v)
    action = _seek_at(a, P0)
    assert (action == STOP and a.mode == Mode.STOP) if stops else (action is None and a.rejections == 1)
    assert a.look_rpev() is (a.last_rpev if own_v >= verifier_v else fake.view)
