"""The evidence rule: the goal belief by hand (sightings, looks, rejections, growth), the switch on its
peak, and the look before STOP, on scripted estimates (an empty map and poses the test sets)."""

import math

import numpy as np
import pytest

from ans_debit.agent.belief import GoalBelief
from ans_debit.agent.config import SwitchConfig
from ans_debit.agent.goal_switch import Mode
from mapping.frames import GridSpec, Pose2D
from perception.types import RPEV
from planning.fmm import FORWARD, LEFT, RIGHT, STOP
from tests.test_switch import P0, T, _seek_at, est, make

SPEC = GridSpec(-5.0, -5.0, 0.1, 100, 100)


def test_a_sighting_is_a_gaussian_bump_of_its_weight():
    b = GoalBelief(SPEC)
    b.add(1.0, -2.0, 0.8, 0.3)
    peak, xz = b.peak()
    assert peak == pytest.approx(0.8, rel=0.06) and xz == pytest.approx((1.0, -2.0), abs=0.06)
    r, c = SPEC.world_to_cell(1.0 + 0.3, -2.0)  # one sigma to the side: exp(-1/2) of the peak, by hand
    cx = SPEC.origin_x + (c + 0.5) * 0.1
    cz = SPEC.origin_z + (r + 0.5) * 0.1
    d2 = (cx - 1.0) ** 2 + (cz + 2.0) ** 2
    assert b.mass[r, c] == pytest.approx(0.8 * math.exp(-0.5 * d2 / 0.09), rel=1e-5)
    assert b.mass[SPEC.world_to_cell(1.0 + 1.0, -2.0)] == 0.0  # beyond 3 sigma: nothing
    b.add(1.0, -2.0, 0.8, 0.3)  # evidence adds up
    assert b.peak()[0] == pytest.approx(1.6, rel=0.06)


def test_a_look_fades_what_it_sees_except_this_steps_sighting():
    b = GoalBelief(SPEC)
    b.add(1.0, -2.0, 1.0, 0.3)
    b.add(-2.0, 2.0, 1.0, 0.3)
    before = b.mass.copy()
    seen = np.zeros(SPEC.shape, bool)
    seen[:, :50] = True  # the left half of the map (x < 0)
    b.look(seen, 0.25)
    assert np.allclose(b.mass[:, :50], 0.25 * before[:, :50]) and np.array_equal(b.mass[:, 50:], before[:, 50:])
    b2 = GoalBelief(SPEC)
    b2.add(-2.0, 2.0, 1.0, 0.3)
    b2.look(np.ones(SPEC.shape, bool), 0.0, keep=(-2.0, 2.0, 0.5))  # the sighting's own place is kept
    assert b2.peak()[0] == pytest.approx(1.0, rel=0.06)
    b2.look(np.ones(SPEC.shape, bool), 1.0)  # v >= T: nothing fades
    assert b2.peak()[0] == pytest.approx(1.0, rel=0.06)


def test_a_rejected_place_stays_empty_and_the_belief_grows_with_the_map():
    b = GoalBelief(SPEC)
    b.add(1.0, -2.0, 1.0, 0.3)
    b.reject(1.0, -2.0, 1.0)
    assert b.peak() == (0.0, None) and b.rejected_points == [(1.0, -2.0)]
    b.add(1.2, -2.0, 1.0, 0.3)  # inside the rejected disk: no evidence there
    inside = b.rejected
    assert (b.mass[inside] == 0).all() and b.mass.max() > 0  # the bump's tail outside the disk remains
    b.add(3.0, 3.0, 0.7, 0.3)
    peak, xz = b.peak()
    grown = GridSpec(SPEC.origin_x - 2.0, SPEC.origin_z - 1.0, 0.1, 130, 140)
    b.grow(10, 20, grown)
    assert b.mass.shape == (130, 140) and b.rejected.shape == (130, 140)
    p2, xz2 = b.peak()
    assert p2 == peak and xz2 == pytest.approx(xz)  # the same place in the episode frame
    assert b.rejected[grown.world_to_cell(1.0, -2.0)]


def test_the_evidence_rule_needs_more_than_one_sighting_and_forgets_a_lone_one():
    a = make(rule="evidence", evidence_level=2.0, evidence_miss=0.5)
    seen = np.zeros(a.map.spec.shape, bool)
    a.goal.evidence(P0, est(2.0, v=0.9), seen)  # one sighting: 0.9 < 2 T = 1.0
    assert a.mode == Mode.EXPLORE and a.switch_step is None
    everything = np.ones(a.map.spec.shape, bool)
    for _ in range(3):  # looking at it and seeing nothing (v = 0) fades it: 0.9 * 0.5^3
        a.goal.evidence(P0, est(2.0, v=0.0), everything)
    assert a.belief.peak()[0] == pytest.approx(0.9 * 0.125, rel=0.06)
    a.goal.evidence(P0, est(2.0, v=0.8), seen)  # a second sighting there: 0.11 + 0.8 < 1.0, not yet
    assert a.mode == Mode.EXPLORE
    # two sightings in a row at the same place do: seek its peak, recorded as the switch step
    b = make(rule="evidence", evidence_level=2.0)
    b.step_i = 4
    b.goal.evidence(P0, est(2.0, v=0.6), seen)
    b.goal.evidence(P0, est(2.0, v=0.6), seen)
    assert b.mode == Mode.SEEK and b.switch_step == 4 and np.allclose(b.fused, [0.0, -2.0], atol=0.05)
    # T keeps its meaning: v == T is not a sighting
    c = make(rule="evidence", evidence_level=0.5)
    c.goal.evidence(P0, est(2.0, v=T), seen)
    assert c.belief.peak() == (0.0, None) and c.mode == Mode.EXPLORE


def test_the_evidence_rule_falls_back_when_the_peak_fades():
    a = make(rule="evidence", evidence_level=1.0, evidence_release=0.5, evidence_miss=1.0)
    seen = np.zeros(a.map.spec.shape, bool)
    a.goal.evidence(P0, est(2.0, v=0.9), seen)
    assert a.mode == Mode.SEEK
    a.goal.evidence(P0, est(2.0, v=0.2), np.ones(a.map.spec.shape, bool))  # factor 1 - (1 - 0.4) = 0.4: 0.36 < 0.25?
    assert a.mode == Mode.SEEK  # 0.36 >= 0.5 * 0.5
    a.goal.evidence(P0, est(2.0, v=0.2), np.ones(a.map.spec.shape, bool))  # 0.144 < 0.25
    assert a.mode == Mode.EXPLORE and a.fused is None


def test_look_before_stop_turns_to_the_goal_heading_and_stops_only_on_confirmation():
    # the goal camera 0.3 m ahead, looking to the agent's left (its forward axis is the agent's -x)
    left = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # R: goal forward (0,0,1) -> (-1,0,0)
    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_ratio=0.6)
    a.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), left, 0.9))
    a.last_rpev = RPEV(np.array([0.0, 0.0, 0.3]), left, 0.1)  # arriving: not seen from here
    assert _seek_at(a, P0) == LEFT and a.confirm["yaw"] == pytest.approx(math.pi / 2)
    pose = P0
    for k in range(8):  # 90 deg at 10 deg a turn: keeps turning left while v stays low
        pose = Pose2D(0.0, 0.0, math.radians(10 * (k + 1)))
        assert _seek_at(a, pose) == LEFT
    pose = Pose2D(0.0, 0.0, math.pi / 2)
    a.last_rpev = RPEV(np.array([0.0, 0.0, 0.2]), np.eye(3), 0.9)  # facing it: v > T, 0.2 m away
    assert _seek_at(a, pose) == STOP and a.mode == Mode.STOP
    # not confirmed: the place is rejected, exploring resumes, and an estimate there no longer switches
    b = make(confirm_stop=True, stop_distance_m=0.35, confirm_max_turns=2)
    b.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), left, 0.9))
    b.last_rpev = RPEV(np.array([0.0, 0.0, 0.3]), left, 0.05)
    assert _seek_at(b, P0) == LEFT and _seek_at(b, Pose2D(0.0, 0.0, 0.17)) == LEFT
    assert _seek_at(b, Pose2D(0.0, 0.0, 0.35)) is None  # two turns spent, best v 0.05 < 0.6 T
    assert b.mode == Mode.EXPLORE and b.rejections == 1 and b.fused is None
    b.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.4]), left, 0.9))
    assert b.mode == Mode.EXPLORE and b.switch_step == 0
    # a goal heading to the right turns right
    right = left.T
    c = make(confirm_stop=True, stop_distance_m=0.35)
    c.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), right, 0.9))
    c.last_rpev = RPEV(np.array([0.0, 0.0, 0.3]), right, 0.1)
    assert _seek_at(c, P0) == RIGHT


@pytest.mark.parametrize("ratio, stops", [(None, False), (0.6, True)])
def test_a_weak_near_view_stops_only_with_a_confirm_ratio_below_one(ratio, stops):
    """Facing the goal's heading, the best view of the look within the confirm distance gave v = 0.45 < T:
    by default (ratio 1) that is no confirmation (the place is rejected); with ratio 0.6 it is (0.45 >= 0.3)."""
    left = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    extra = {} if ratio is None else {"confirm_ratio": ratio}
    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_max_turns=2, **extra)
    a.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), left, 0.9))
    a.last_rpev = RPEV(np.array([0.0, 0.0, 0.3]), left, 0.45)
    assert _seek_at(a, P0) == LEFT and _seek_at(a, Pose2D(0.0, 0.0, 0.17)) == LEFT
    out = _seek_at(a, Pose2D(0.0, 0.0, 0.35))  # two turns spent
    if stops:
        assert out == STOP and a.mode == Mode.STOP and a.rejections == 0
    else:
        assert out is None and a.mode == Mode.EXPLORE and a.rejections == 1


@pytest.mark.parametrize("facing", [False, True])
def test_with_confirm_facing_only_a_view_facing_the_goal_heading_confirms(facing):
    """Arriving facing away from the goal's believed heading (90 deg to the left), the first view gives
    v = 0.9, 0.3 m away: it STOPs at once by default; with ``confirm_facing`` it turns instead, and facing
    the heading the view decides (v 0.4 < T: rejected; and 0.9 there: STOP)."""
    left = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    for facing_v, stops in ((0.4, False), (0.9, True)):
        a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_facing=facing)
        a.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), left, 0.9))
        a.last_rpev = RPEV(np.array([0.0, 0.0, 0.3]), left, 0.9)  # on arrival: v > T, near, facing away
        out = _seek_at(a, P0)
        if not facing:
            assert out == STOP and a.mode == Mode.STOP
            return
        assert out == LEFT and a.mode == Mode.SEEK
        for k in range(8):  # turning: the views on the way (v 0.9, near) confirm nothing
            assert _seek_at(a, Pose2D(0.0, 0.0, math.radians(10 * (k + 1)))) == LEFT
        a.last_rpev = RPEV(np.array([0.0, 0.0, 0.2]), np.eye(3), facing_v)
        out = _seek_at(a, Pose2D(0.0, 0.0, math.pi / 2))
        assert (out == STOP) is stops and a.rejections == (0 if stops else 1)
        assert a.mode == (Mode.STOP if stops else Mode.EXPLORE)


@pytest.mark.parametrize("tol", [None, 5.0, 25.0, 35.0])
def test_confirm_facing_deg_lets_a_view_short_of_the_heading_confirm(tol):
    """The goal's believed heading 90 deg to the left; the agent turns towards it, every view placing the goal
    0.3 m away, v 0.9 only on the views within 35 deg of the heading. By default (half a turn, and 5 deg, the
    same) it STOPs on the view that faces the heading, after 9 turns; with ``confirm_facing_deg`` 25 on the
    view 20 deg short of it, after 7; with 35 on the first view with v > T (30 deg short, after 6); a view
    outside the tolerance with v > T refines nothing here (``confirm_max_refines`` 0) and confirms nothing."""
    left = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_facing=True,
             confirm_facing_deg=tol, confirm_max_refines=0)  # fmt: skip
    a.goal.switch(P0, RPEV(np.array([0.0, 0.0, 0.3]), left, 0.9))
    out, k = None, 0
    while k < 12:
        yaw = 10.0 * k
        a.last_rpev = RPEV(np.array([0.0, 0.0, 0.3]), np.eye(3), 0.9 if 90.0 - yaw <= 35.0 else 0.3)
        out = _seek_at(a, Pose2D(0.0, 0.0, math.radians(yaw)))
        if out != LEFT:
            break
        k += 1
    assert out == STOP and a.mode == Mode.STOP and a.rejections == 0
    assert k == {None: 9, 5.0: 9, 25.0: 7, 35.0: 6}[tol], (tol, k)


@pytest.mark.parametrize("approach", [False, True])
def test_with_confirm_approach_a_confirmed_goal_farther_on_is_walked_to_before_stop(approach):
    """Arrived at the target, the view confirms (v 0.9) but places the goal 0.8 m ahead: by default the agent
    STOPs where it stands; with ``confirm_approach`` it walks forward to that estimate (no second look: the
    views on the way are ignored) and STOPs there."""
    a = make(confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_approach=approach)
    a.goal.switch(P0, est(0.3))
    a.last_rpev = est(0.8)  # facing the goal's heading (R = I): no turn needed
    out = _seek_at(a, P0)
    if not approach:
        assert out == STOP and a.mode == Mode.STOP
        return
    assert out == FORWARD and a.mode == Mode.SEEK and a.confirm is None
    assert a.fused == pytest.approx([0.0, -0.8])  # forward is -z at yaw 0
    a.last_rpev = est(0.1, v=0.05)  # the goal out of sight on the way: no look, no rejection
    assert _seek_at(a, Pose2D(0.0, -0.25, 0.0)) == FORWARD
    assert _seek_at(a, Pose2D(0.0, -0.55, 0.0)) == STOP and a.mode == Mode.STOP and a.rejections == 0


def test_the_confirm_ratio_left_unset_is_the_perceptions_own_and_the_run_records_it():
    from dataclasses import replace

    from ans_debit.agent.config import AgentConfig, with_confirm_ratio
    from ans_debit.runs.config import RunConfig
    from ans_debit.runs.runner import resolve

    ratio = {p: with_confirm_ratio(AgentConfig(perception=p)).switch.confirm_ratio for p in ("oracle", "debit", "none")}
    assert ratio == {"oracle": 0.6, "debit": 1.0, "none": 1.0}
    mine = AgentConfig(perception="oracle", switch=SwitchConfig(confirm_ratio=0.8))
    assert with_confirm_ratio(mine) is mine
    assert make().config.switch.confirm_ratio == 1.0  # the agent fills it in itself
    base = RunConfig()
    cfg = replace(base, agent=replace(base.agent, perception="oracle", mapper="gt", pose="gt"))
    cfg = replace(cfg, episodes=replace(cfg.episodes, num_episodes=1))
    assert resolve(cfg)[0].agent.switch.confirm_ratio == 0.6


@pytest.mark.parametrize("rule", ["first", "evidence"])
def test_a_look_that_sees_the_goal_farther_on_refines_the_target_instead_of_rejecting(rule):
    """Arrived at an estimate 0.3 m ahead, the look sees the goal (v > T) 2.5 m on: the target moves there
    (seek again, nothing rejected), at most ``confirm_max_refines`` times in a row; with 0 the place is
    judged as before (rejected: the view was not within the confirm distance)."""
    a = make(rule=rule, confirm_stop=True, stop_distance_m=0.35, confirm_distance_m=1.0, confirm_max_refines=2)
    a.mode, a.fused, a.fused_w = Mode.SEEK, np.array([0.0, -0.3]), 1.0
    a.last_rpev = est(2.5, v=0.9)
    action = _seek_at(a, P0)
    assert action is not None and action != STOP
    assert a.mode == Mode.SEEK and a.confirm is None and a.rejections == 0 and a.refines == 1
    assert np.allclose(a.fused, [0.0, -2.5], atol=0.1)
    if rule == "evidence":  # the belief's peak moved with it, the place stood on forgot
        peak, xz = a.belief.peak()
        assert np.allclose(xz, [0.0, -2.5], atol=0.15) and a.belief.mass[a.map.spec.world_to_cell(0.0, -0.3)] == 0
    # arrived at the refined target, seen farther again: the second refine; a third is not allowed
    a.fused = np.array([0.0, -0.3])
    assert _seek_at(a, P0) != STOP and a.refines == 2
    a.fused = np.array([0.0, -0.3])
    a.last_rpev = est(2.5, v=0.9)
    assert _seek_at(a, P0) is None and a.rejections == 1 and a.refines == 0 and a.mode == Mode.EXPLORE
    # confirm_max_refines 0: not confirmed, not refined: rejected
    b = make(rule=rule, confirm_stop=True, stop_distance_m=0.35, confirm_max_turns=0, confirm_max_refines=0)
    b.mode, b.fused, b.fused_w = Mode.SEEK, np.array([0.0, -0.3]), 1.0
    b.last_rpev = est(2.5, v=0.9)
    assert _seek_at(b, P0) is None and b.rejections == 1 and b.mode == Mode.EXPLORE


def test_an_unreachable_peak_is_forgotten_so_the_agent_does_not_switch_straight_back():
    """Evidence rule: the seek falls back after ``unreachable_steps`` plans; the belief clears that place (new
    sightings may build it again), else its peak would switch back at the next step, for the whole episode."""
    a = make(rule="evidence", evidence_level=1.0, unreachable_steps=3)
    seen = np.zeros(a.map.spec.shape, bool)
    a.goal.evidence(P0, est(2.0, v=0.9), seen)
    assert a.mode == Mode.SEEK
    gr, gc = a.map.spec.world_to_cell(0.0, -2.0)
    a.map.data[0, gr - 8 : gr + 9, gc - 8 : gc + 9] = 1.0  # a box of obstacles around the goal
    a.map.data[0, gr - 3 : gr + 4, gc - 3 : gc + 4] = 0.0
    for _ in range(2):
        assert _seek_at(a, P0) is not None and a.mode == Mode.SEEK
    assert _seek_at(a, P0) is None and a.mode == Mode.EXPLORE
    a.goal.evidence(P0, est(2.0, v=0.0), seen)  # nothing new seen: no switch back
    assert a.mode == Mode.EXPLORE and a.belief.peak()[0] < 1.0 * T  # only the bump's tail is left
    assert not a.belief.rejected.any()  # not rejected for good: a new sighting there counts again
    a.goal.evidence(P0, est(2.0, v=0.9), seen)
    assert a.mode == Mode.SEEK
