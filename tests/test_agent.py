import math

import numpy as np
import pytest

from ans_debit.agent.config import AgentConfig, SwitchConfig
from ans_debit.agent.goal_switch import Mode, goal_point_from_t
from ans_debit.agent.navigator import ANSAgent
from ans_debit.runs.episode_sets import stratified_order
from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
from ans_debit.sim.privileged import EnvPrivileged
from mapping.frames import Pose2D


def test_goal_point_from_camera_translation():
    # at yaw 0 the agent looks along -Z; t = 2 m forward, 1 m right
    x, z = goal_point_from_t(Pose2D(1.0, 1.0, 0.0), np.array([1.0, 0.3, 2.0]))
    assert math.isclose(x, 2.0) and math.isclose(z, -1.0)
    x, z = goal_point_from_t(Pose2D(0.0, 0.0, math.pi / 2), np.array([0.0, 0.0, 1.0]))  # facing -X
    assert math.isclose(x, -1.0) and abs(z) < 1e-12


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="unknown mapper 'lidar'.*choose one of depth, learned, gt"):
        ANSAgent(AgentConfig(mapper="lidar"))
    with pytest.raises(ValueError, match="outside"):
        ANSAgent(AgentConfig(mapper="depth", switch=SwitchConfig(threshold=1.5)))


@pytest.fixture(scope="module")
def eps():
    return stratified_order(shipped_episodes("val"))[:3]


def rollout(eps, i, cfg, noise_perception=0.0):
    env = ImageNavEnv(episodes=eps, depth_sensor=True)
    agent = ANSAgent(cfg)
    obs, info = env.reset(seed=i, options={"episode_index": i})
    agent.reset(i, EnvPrivileged(env))
    traj, modes = [], []
    term = False
    for _ in range(700):
        a = agent.act({k: obs[k] for k in agent.sensors})
        traj.append(tuple(info["agent_pose"]))
        modes.append(agent.mode)
        assert env.grid.is_navigable(info["agent_pose"][0], info["agent_pose"][1])
        assert 0.0 <= agent.map.data.min() and agent.map.data.max() <= 1.0
        obs, _, term, _, info = env.step(a)
        if term:
            break
    return term, info, traj, modes, agent


def test_oracle_navigator_succeeds_and_is_deterministic(eps):
    cfg = AgentConfig(mapper="gt", pose="gt", perception="oracle")
    for i in range(len(eps)):
        term, info, traj, modes, agent = rollout(eps, i, cfg)
        assert term and info["success"], (i, info["geodesic_distance"])
        assert agent.switch_step is not None and modes[-1] == Mode.STOP
        # latch: once seeking, the agent does not go back to exploring in these episodes
        k = modes.index(Mode.SEEK)
        assert all(m in (Mode.SEEK, Mode.STOP) for m in modes[k:])
    a = rollout(eps, 1, AgentConfig(mapper="depth", pose="odometry", perception="oracle"))[2]
    b = rollout(eps, 1, AgentConfig(mapper="depth", pose="odometry", perception="oracle"))[2]
    assert a == b


def test_threshold_one_never_switches(eps):
    term, info, traj, modes, agent = rollout(
        eps, 0, AgentConfig(mapper="gt", pose="gt", perception="oracle", switch=SwitchConfig(threshold=1.0))
    )
    assert agent.switch_step is None and Mode.SEEK not in modes


def test_fusion_gates_outliers(eps):
    env = ImageNavEnv(episodes=eps, depth_sensor=True)
    agent = ANSAgent(AgentConfig(mapper="gt", pose="gt", perception="oracle"))
    obs, info = env.reset(seed=0, options={"episode_index": 0})
    agent.reset(0, EnvPrivileged(env))
    seq = iter([np.array([0.0, 0.0, 2.0])] * 5 + [np.array([0.0, 0.0, 8.0])])

    class Fake:
        def reset(self, goal_rgb):
            pass

        def __call__(self, o):
            from perception.types import RPEV

            return RPEV(next(seq), np.eye(3), 0.9)

    agent.perception = Fake()
    for _ in range(6):
        agent.act(obs)
    pose = agent.pose_source(obs)
    expect = np.array([pose.x - 2.0 * math.sin(pose.yaw), pose.z - 2.0 * math.cos(pose.yaw)])  # 2 m ahead
    # five estimates at 2 m and one outlier at 8 m: the fused point moves by less than 0.15 m
    assert np.linalg.norm(agent.fused - expect) < 0.15


def test_the_detector_in_its_own_thread_changes_nothing(eps):
    """``parallel_perception``: DEBiT runs in a second thread while the learned mapper and the corrected pose
    work; the rollout (every pose, mode and prediction) is the one of the sequential agent, bit for bit."""

    def run(parallel):
        env = ImageNavEnv(episodes=eps, depth_sensor=False)
        agent = ANSAgent(AgentConfig(parallel_perception=parallel))
        obs, info = env.reset(seed=2, options={"episode_index": 2})
        agent.reset(2, EnvPrivileged(env))
        out = []
        for _ in range(60):
            a = agent.act({k: obs[k] for k in agent.sensors})
            r = agent.last_rpev
            out.append((a, tuple(info["agent_pose"]), agent.mode, r.v, tuple(r.t), agent.map.data.sum()))
            obs, _, term, _, info = env.step(a)
            if term:
                break
        return out, agent

    seq, a0 = run(False)
    par, a1 = run(True)
    assert a0._parallel is False and a1._parallel is True  # the thread really ran the detector
    assert len(seq) == len(par) and seq == par


def test_bumps_are_kept_and_forgotten_only_when_they_alone_close_every_way(eps):
    """A forward step into something the map does not show marks that cell for good (the planner goes around
    it); bumped cells that close every way were misplaced, and the agent forgets them instead of turning for
    ever."""
    env = ImageNavEnv(episodes=eps, depth_sensor=True)
    from mapping.global_map import MapConfig

    agent = ANSAgent(AgentConfig(mapper="depth", pose="gt", perception="none", map=MapConfig(bump_memory=True)))
    obs, _ = env.reset(seed=0, options={"episode_index": 0})
    agent.reset(0, EnvPrivileged(env))
    agent.act({k: obs[k] for k in agent.sensors})
    pose = agent.last_pose
    r, c = (int(v) for v in agent._cell(pose))
    bump = agent.planner.note_motion((r, c), pose.yaw, 1, 0.0)
    agent.map.mark_bump(bump, pose, 3.6)
    assert agent.map.bumped.sum() == 1 and agent.map.blocked[bump] == 1
    goal = np.array([[r - 30, c]])  # 1.5 m ahead
    out = agent._plan((r, c), pose.yaw, goal)
    assert out.reachable and agent.map.bumped.sum() == 1 and agent.bumps_forgotten == 0
    ring = np.zeros_like(agent.map.bumped)  # bumped cells all around the agent: no way out
    ring[r - 8 : r + 9, c - 8 : c + 9] = True
    ring[r - 7 : r + 8, c - 7 : c + 8] = False
    agent.map.bumped |= ring
    out = agent._plan((r, c), pose.yaw, goal)
    assert out.reachable and not agent.map.bumped.any() and agent.bumps_forgotten == 1


def _left_runs(actions, at_least):
    """(start, end) of the runs of at least ``at_least`` consecutive LEFT actions."""
    from planning.fmm import LEFT

    runs, start = [], None
    for i, a in enumerate(list(actions) + [None]):
        if a == LEFT and start is None:
            start = i
        elif a != LEFT and start is not None:
            if i - start >= at_least:
                runs.append((start, i))
            start = None
    return runs


def test_look_every_m_turns_a_full_circle_after_each_stretch_walked(eps):
    def go(look, until=None, within=None):
        cfg = AgentConfig(
            mapper="gt",
            pose="gt",
            perception="oracle",
            switch=SwitchConfig(threshold=1.0),
            initial_spin=False,
            look_every_m=look,
            look_until_step=until,
            look_within_m=within,
        )
        env = ImageNavEnv(episodes=eps, depth_sensor=True)
        agent = ANSAgent(cfg)
        obs, info = env.reset(seed=0, options={"episode_index": 0})
        agent.reset(0, EnvPrivileged(env))
        acts, where = [], [tuple(info["agent_pose"][:2])]
        for _ in range(160):
            acts.append(agent.act({k: obs[k] for k in agent.sensors}))
            obs, _, term, _, info = env.step(acts[-1])
            where.append(tuple(info["agent_pose"][:2]))
        return acts, where, agent.full_turn_steps

    from planning.fmm import FORWARD

    acts, where, full = go(1.0)
    walk = [math.dist(where[i], where[i + 1]) if a == FORWARD else 0.0 for i, a in enumerate(acts)]
    runs = _left_runs(acts, full)
    assert len(runs) >= 2
    prev = 0
    for s, e in runs:
        walked = sum(walk[prev:s])
        assert 1.0 <= walked <= 1.0 + 0.3, (s, walked)  # the circle follows the first metre walked
        prev = e
    assert not _left_runs(go(None)[0], full)  # without it: no circle on the way
    late = runs[1][0]  # with a step limit before the second circle: only the first one
    assert [s for s, _ in _left_runs(go(1.0, until=late)[0], full)] == [runs[0][0]]
    dists = [math.dist(where[s], where[0]) for s, _ in runs]
    lim = min(dists) + 0.05  # the nearest circle's distance from the start: circles beyond it are left out
    assert max(dists) > lim + 0.25, dists
    acts_w, where_w, _ = go(1.0, within=lim)  # near the start only
    near = [math.dist(where_w[s], where_w[0]) for s, _ in _left_runs(acts_w, full)]
    assert near and max(near) <= lim + 0.05, (near, lim)


def test_circle_gain_counts_the_unseen_ground_in_sight():
    """Against a brute-force count: every unexplored cell within range whose straight line from the agent
    crosses no obstacle."""
    from types import SimpleNamespace

    rng = np.random.default_rng(5)
    n, res = 160, 0.05
    ob = np.zeros((n, n), np.float32)
    ob[40:120, 100] = 1  # a wall east of the agent
    ob[60:64, 60:70] = 1  # a box
    ex = np.zeros((n, n), np.float32)
    ex[50:110, 50:100] = 1  # what the map has seen
    ex[rng.random((n, n)) < 0.05] = 1
    cfg = AgentConfig()
    R = cfg.projection.vision_range_cells * cfg.projection.resolution_m / res
    fake = SimpleNamespace(
        map=SimpleNamespace(obstacle=ob, explored=ex, spec=SimpleNamespace(resolution_m=res, shape=(n, n))),
        config=cfg,
    )
    got = ANSAgent.circle_gain_m2(fake, (80.0, 80.0))
    want = 0
    for r in range(n):
        for c in range(n):
            d = math.hypot(r - 80, c - 80)
            if d < 1 or d > R or ex[r, c] > 0.5:
                continue
            k = int(2 * d) + 2
            line = [(round(80 + (r - 80) * t), round(80 + (c - 80) * t)) for t in np.linspace(0, 1, k)]
            if not any(ob[a, b] > 0.5 for a, b in line):
                want += 1
    want *= res * res
    assert want > 3.0
    assert abs(got - want) <= 0.15 * want, (got, want)
    ex[:] = 1
    assert ANSAgent.circle_gain_m2(fake, (80.0, 80.0)) == 0.0


def _explored_room(agent, half_m=2.0):
    """The agent's map: a 4 x 4 m room around the origin, explored, walled, and walked all over (every cell
    within 1.5 m of the trajectory): no frontier and no revisit point left for the plain rule."""
    m, s = agent.map, agent.map.spec
    r0, c0 = s.world_to_cell(-half_m, -half_m)
    r1, c1 = s.world_to_cell(half_m, half_m)
    m.data[1, r0 : r1 + 1, c0 : c1 + 1] = 1.0
    m.data[0, r0 : r1 + 1, c0], m.data[0, r0 : r1 + 1, c1], m.data[0, r0, c0 : c1 + 1], m.data[0, r1, c0 : c1 + 1] = (
        1.0, 1.0, 1.0, 1.0,
    )  # fmt: skip
    for x in np.arange(-1.5, 1.6, 0.5):  # a lawn-mower walk every 0.5 m
        for z in np.arange(-1.5, 1.6, 0.1):
            r, c = s.world_to_cell(float(x), float(z))
            m.data[3, r, c] = 1.0
    return r0, c0, r1, c1


def test_revisit_again_goes_on_touring_a_map_explored_without_the_goal():
    """A map explored and walked all over: the plain agent has no revisit point left (it would turn in place
    for the rest of the episode); with ``revisit_again`` it gets one inside the room, at least 1.5 m from the
    agent and from every earlier revisit point, and a new round starts once those are used up (never straight
    back to the last one)."""
    plain = ANSAgent(AgentConfig(mapper="depth", pose="odometry", perception="none", revisit_again=False))
    plain.reset(0)
    _explored_room(plain)
    here = plain.map.spec.world_to_cell(0.0, 0.0)
    assert plain._revisit_goal(here) is None
    a = ANSAgent(AgentConfig(mapper="depth", pose="odometry", perception="none", revisit_again=True))
    a.reset(0)
    r0, c0, r1, c1 = _explored_room(a)
    res = a.map.spec.resolution_m
    points = []
    for _ in range(12):
        p = a._revisit_goal(here)
        assert p is not None and r0 < p[0] < r1 and c0 < p[1] < c1
        assert math.hypot(p[0] - here[0], p[1] - here[1]) * res >= 1.5
        if a.revisit_done:
            assert math.hypot(p[0] - a.revisit_done[-1][0], p[1] - a.revisit_done[-1][1]) * res >= 1.5
        points.append(p)
        a.revisit_done.append(p)
    assert len(set(points)) >= 3  # a tour, not one place
