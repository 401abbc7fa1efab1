"""Instance-ImageNav's object estimate (ans_debit.agent.goal_object) and the navigator that seeks the object.

References are built independently: goal cameras are placed in the world with ``camera_to_world`` and
their (t, R) seen from an agent come from ``relative_transform`` of the two transforms; the object point
is where a hand-placed obstacle block starts along a known line.
"""

import json
import math

import numpy as np
import pytest

from ans_debit.agent.goal_object import ObjectSighting, footprint_point, sighting_from_rpev
from mapping.frames import GridSpec, Pose2D, camera_to_world, relative_transform

AGENT_H = 1.25


def rel(agent: Pose2D, goal_xz, goal_yaw, goal_h, goal_pitch_deg):
    """(t, R) of a goal camera in an agent camera: the simulator's label convention, from two transforms."""
    Ta = camera_to_world(agent.x, agent.z, agent.yaw, AGENT_H)
    Tg = camera_to_world(goal_xz[0], goal_xz[1], goal_yaw, goal_h, math.radians(goal_pitch_deg))
    T = relative_transform(Ta, Tg)
    return T[:3, 3], T[:3, :3]


@pytest.mark.parametrize("agent", [Pose2D(0.0, 0.0, 0.0), Pose2D(1.3, -2.0, 2.1), Pose2D(-0.7, 0.4, -1.2)])
@pytest.mark.parametrize("pitch", [-40.0, -15.0, -5.0])
def test_sighting_recovers_the_goal_cameras_centre_axis_and_floor_reach(agent, pitch):
    goal, gyaw, gh = (2.0, -1.5), 0.7, 1.4
    t, R = rel(agent, goal, gyaw, gh, pitch)
    for height in (gh, None):  # the episode's height, or t's vertical component
        sg = sighting_from_rpev(agent, t, R, AGENT_H, height, max_range_m=50.0)
        assert (sg.x, sg.z) == pytest.approx(goal, abs=1e-9)
        assert (sg.dx, sg.dz) == pytest.approx((-math.sin(gyaw), -math.cos(gyaw)), abs=1e-9)
        assert sg.reach_m == pytest.approx(gh / math.tan(math.radians(-pitch)), rel=1e-9)
    assert sighting_from_rpev(agent, t, R, AGENT_H, gh, max_range_m=2.0).reach_m == min(2.0, sg.reach_m)


def test_a_level_or_upward_axis_reaches_the_cap_and_a_vertical_one_nowhere():
    agent = Pose2D(0.0, 0.0, 0.0)
    for pitch in (0.0, 10.0):
        t, R = rel(agent, (1.0, -1.0), 0.0, 1.2, pitch)
        assert sighting_from_rpev(agent, t, R, AGENT_H, 1.2, max_range_m=3.0).reach_m == 3.0
    t, R = rel(agent, (1.0, -1.0), 0.0, 1.2, -90.0)
    sg = sighting_from_rpev(agent, t, R, AGENT_H, 1.2)
    assert sg.reach_m == 0.0 and (sg.x, sg.z) == pytest.approx((1.0, -1.0), abs=1e-9)


def test_a_measured_object_point_is_kept_on_the_floor_plane():
    agent = Pose2D(1.0, 2.0, math.radians(90.0))  # facing -x
    t, R = rel(agent, (0.0, 2.0), math.radians(90.0), 1.2, -20.0)
    sg = sighting_from_rpev(agent, t, R, AGENT_H, 1.2, object_t=np.array([0.5, 0.3, 2.0]))  # 2 m ahead, 0.5 right
    assert sg.point == pytest.approx((-1.0, 1.5), abs=1e-9)
    assert sighting_from_rpev(agent, t, R, AGENT_H, 1.2).point is None


def grid_with_block(spec: GridSpec, x0, x1, z0, z1) -> np.ndarray:
    m = np.zeros(spec.shape, np.float32)
    rows, cols = np.mgrid[0 : spec.rows, 0 : spec.cols]
    x, z = spec.cell_to_world(rows, cols)
    m[(x >= x0) & (x <= x1) & (z >= z0) & (z <= z1)] = 1.0
    return m


def test_the_axis_stops_at_the_first_obstacle_and_otherwise_at_its_reach():
    spec = GridSpec(-5.0, -5.0, 0.05, 200, 200)
    obst = grid_with_block(spec, 1.6, 2.4, -0.3, 0.3)  # a block 1.6 m ahead along +x
    sg = ObjectSighting(0.0, 0.0, 1.0, 0.0, 3.0)
    x, z, hit = sg.on_map(obst, spec)
    assert hit and x == pytest.approx(1.6, abs=0.05) and abs(z) <= 0.05
    assert obst[spec.world_to_cell(x, z)] == 1.0
    x, z, hit = ObjectSighting(0.0, 0.0, 1.0, 0.0, 1.2).on_map(obst, spec)  # the axis meets the floor first
    assert not hit and (x, z) == pytest.approx((1.2, 0.0))
    x, z, hit = ObjectSighting(0.0, 0.0, -1.0, 0.0, 3.0).on_map(obst, spec)  # the other way: nothing
    assert not hit and (x, z) == pytest.approx((-3.0, 0.0))
    x, z, hit = ObjectSighting(4.9, 0.0, 1.0, 0.0, 3.0).on_map(obst, spec)  # off the map: free
    assert not hit and x == pytest.approx(7.9)
    # the search starts start_m from the camera: a camera 0.1 m before the block finds it 0.15 m out
    x, z, hit = ObjectSighting(1.5, 0.0, 1.0, 0.0, 3.0).on_map(obst, spec)
    assert hit and x == pytest.approx(1.65, abs=0.03)
    thin = grid_with_block(spec, 1.52, 1.58, -0.3, 0.3)  # within start_m of the camera: not the object
    assert not ObjectSighting(1.5, 0.0, 1.0, 0.0, 3.0).on_map(thin, spec)[2]


def test_footprint_point_is_the_nearest_cell():
    spec = GridSpec(0.0, 0.0, 0.1, 50, 50)
    m = grid_with_block(spec, 2.0, 3.0, 2.0, 3.0) > 0
    assert footprint_point(m, spec, (0.0, 2.5)) == pytest.approx((2.05, 2.45), abs=0.051)
    assert footprint_point(np.zeros((50, 50), bool), spec, (0.0, 0.0)) is None


# ------------------------------------------------------------------------ the navigator on the task
@pytest.fixture(scope="module")
def iin_env():
    from ans_debit.runs.episode_sets import stratified_order
    from ans_debit.sim.envs import InstanceImageNavEnv, shipped_episodes

    eps = stratified_order(shipped_episodes("val", "instance_imagenav"))
    return InstanceImageNavEnv(episodes=eps[:14], depth_sensor=True), eps


def test_the_env_observes_the_goal_cameras_spec(iin_env):
    env, eps = iin_env
    obs, _ = env.reset(seed=0, options={"episode": eps[3]})
    c = eps[3].goal_camera
    assert obs["imagegoal_camera"] == pytest.approx([c["hfov_deg"], c["height_m"], c["pitch_deg"]], rel=1e-6)
    assert env.observation_space.contains(obs)


def test_the_privileged_footprint_is_the_objects_box(iin_env):
    from ans_debit.sim.privileged import EnvPrivileged
    from mapping.frames import from_episode_frame

    env, eps = iin_env
    ep = eps[5]
    env.reset(seed=0, options={"episode": ep})
    obj = env.scene.objects[int(ep.goal_object_id)]
    spec = GridSpec(-12.0, -12.0, 0.05, 480, 480)
    fp = EnvPrivileged(env).goal_footprint(spec)
    cells = np.argwhere(fp)
    assert len(cells) > 10
    x, z = spec.cell_to_world(cells[:, 0], cells[:, 1])
    w = [from_episode_frame(env.start_pose, Pose2D(a, b, 0.0)) for a, b in zip(x, z)]
    wx, wz = np.array([p.x for p in w]), np.array([p.z for p in w])
    pad = 0.1  # the navigation grid's cell and this grid's cell
    assert (wx >= obj.lo[0] - pad).all() and (wx <= obj.hi[0] + pad).all()
    assert (wz >= obj.lo[2] - pad).all() and (wz <= obj.hi[2] + pad).all()
    assert fp.sum() * 0.05**2 == pytest.approx((obj.hi[0] - obj.lo[0]) * (obj.hi[2] - obj.lo[2]), rel=0.5)


def test_the_agent_seeks_the_object_and_stops_beside_it(iin_env):
    """Oracle perception on the true map and pose, two short val episodes: with the object estimate the
    agent STOPs within the success distance of the object; seeking the goal camera (the ImageNav target,
    object=camera) it STOPs at the camera, farther away."""
    from ans_debit.agent.config import AgentConfig, InstanceConfig
    from ans_debit.agent.navigator import ANSAgent
    from ans_debit.sim.privileged import EnvPrivileged

    env, eps = iin_env
    for k in (9, 13):
        finals = {}
        for mode in ("axis", "camera", "gt"):
            cfg = AgentConfig(mapper="gt", pose="gt", perception="oracle", instance=InstanceConfig(object=mode))
            agent = ANSAgent(cfg, env.camera, task="instance_imagenav")
            assert "imagegoal_camera" in agent.sensors
            obs, info = env.reset(seed=k, options={"episode": eps[k]})
            agent.reset(k, EnvPrivileged(env))
            for _ in range(300):
                obs, _, term, _, info = env.step(agent.act({s: obs[s] for s in agent.sensors}))
                if term:
                    break
            assert term, (k, mode)
            finals[mode] = info["geodesic_distance"]
        assert finals["axis"] < 1.0 and finals["gt"] < 1.0, (k, finals)
        assert finals["camera"] > finals["axis"] + 0.3, (k, finals)


def test_only_the_object_oracle_gets_the_privileged_handle():
    from ans_debit.agent.components import is_oracle_config
    from ans_debit.agent.config import AgentConfig, InstanceConfig
    from ans_debit.agent.navigator import ANSAgent

    cfg = AgentConfig(mapper="depth", pose="odometry", perception="matching", instance=InstanceConfig(object="gt"))
    assert is_oracle_config(cfg)
    assert not is_oracle_config(AgentConfig(mapper="depth", pose="odometry", perception="matching"))
    with pytest.raises(ValueError, match="oracle"):
        ANSAgent(cfg, task="instance_imagenav").reset(0, None)
    a = ANSAgent(AgentConfig(mapper="depth", pose="odometry", perception="none"), task="instance_imagenav")
    a.reset(0, object())
    assert a.privileged is None
    with pytest.raises(ValueError, match="task"):
        ANSAgent(task="objectnav")


def test_resume_of_an_instance_run_written_before_the_object_estimate(tmp_path):
    """An Instance-ImageNav run written without agent.instance sought the goal camera: it resumes only as
    object=camera (said in one line); an ImageNav run without the section resumes under the defaults."""
    from dataclasses import replace

    from ans_debit.agent.config import InstanceConfig
    from ans_debit.base.configtools import to_dict
    from ans_debit.base.errors import UserError
    from ans_debit.runs.config import RunConfig
    from ans_debit.runs.runner import _check_config_file

    base = RunConfig()
    iin = replace(base, episodes=replace(base.episodes, task="instance_imagenav"))
    for cfg in (base, iin):
        d = to_dict(cfg)
        del d["agent"]["instance"]
        p = tmp_path / f"{cfg.episodes.task}.json"
        p.write_text(json.dumps(d))
        if cfg is base:
            _check_config_file(p, cfg)
            continue
        with pytest.raises(UserError, match="agent.instance.object=camera"):
            _check_config_file(p, cfg)
        _check_config_file(p, replace(cfg, agent=replace(cfg.agent, instance=InstanceConfig(object="camera"))))
        with pytest.raises(UserError, match="max_range_m"):  # the other new settings keep their old meaning
            cam = InstanceConfig(object="camera", max_range_m=2.0)
            _check_config_file(p, replace(cfg, agent=replace(cfg.agent, instance=cam)))


def test_config_of_an_older_run_means_what_it_meant(tmp_path):
    """--config of a run written before settings were added fills them with the values that run went with
    (config.ADDED_KEYS): max fusion, and for an Instance-ImageNav run the goal camera as the target."""
    from ans_debit.base.configtools import to_dict
    from ans_debit.cli import _base_config
    from ans_debit.runs.config import RunConfig

    d = to_dict(RunConfig())
    del d["agent"]["instance"], d["agent"]["map"]["fusion"]
    p = tmp_path / "config.json"
    p.write_text(json.dumps(d))
    cfg = _base_config(str(p))
    assert cfg.agent.map.fusion == "max" and cfg.agent.instance.object == "axis"
    d["episodes"]["task"] = "instance_imagenav"
    p.write_text(json.dumps(d))
    assert _base_config(str(p)).agent.instance.object == "camera"
    d["agent"]["instance"] = {"object": "gt", "max_range_m": 2.0, "goal_radius_m": 0.3, "confirm_range_m": 1.0}
    p.write_text(json.dumps(d))
    assert _base_config(str(p)).agent.instance.max_range_m == 2.0  # present keys are kept


def test_a_threshold_sweep_runs_on_instance_imagenav(tmp_path):
    """`ans-debit sweep --task instance_imagenav`: every threshold's run records the task and the object
    estimate's error where the agent switched (the oracle sees this episode's goal at once)."""
    from ans_debit.cli import main
    from ans_debit.runs.episode_sets import stratified_order
    from ans_debit.sim.envs import shipped_episodes
    from ans_debit.sim.episodes import write_episodes

    f = tmp_path / "one.json.gz"
    write_episodes([stratified_order(shipped_episodes("val", "instance_imagenav"))[13]], f)
    out = tmp_path / "sw"
    argv = ["sweep", "--task", "instance_imagenav", "--episodes-file", str(f), "--thresholds", "0.3,0.6"]
    argv += ["--mapper", "gt", "--pose", "gt", "--perception", "oracle", "--max-steps", "80", "--out", str(out)]
    assert main(argv) == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["thresholds"] == [0.3, 0.6] and doc["config"]["episodes"]["task"] == "instance_imagenav"
    for t in ("0.30", "0.60"):
        cfg = json.loads((out / f"T_{t}" / "config.json").read_text())
        assert cfg["episodes"]["task"] == "instance_imagenav" and cfg["agent"]["instance"]["object"] == "axis"
        rec = json.loads((out / f"T_{t}" / "episodes.jsonl").read_text().splitlines()[0])
        assert rec["switch_step"] is not None and rec["object_error_m"] < 0.5 and rec["success"] == 1.0


@pytest.mark.parametrize("pitch", [-60.0, -30.0, 30.0])
def test_a_tilted_cameras_prediction_in_the_level_frame(pitch):
    """level_rpev against two transforms: the goal camera seen from the pitched camera, turned into the
    level camera's frame, is the goal camera seen from the level camera (t, R and the object point)."""
    from ans_debit.agent.navigator import level_rpev
    from perception.types import RPEV

    agent = Pose2D(0.4, -0.3, 0.6)
    Tg = camera_to_world(2.0, -1.5, 0.7, 1.4, math.radians(-20.0))
    Tl = camera_to_world(agent.x, agent.z, agent.yaw, AGENT_H)
    Tp = camera_to_world(agent.x, agent.z, agent.yaw, AGENT_H, math.radians(pitch))
    lvl, tilt = relative_transform(Tl, Tg), relative_transform(Tp, Tg)
    P = np.array([1.0, 0.2, -2.0, 1.0])  # a world point, seen by both cameras
    r = level_rpev(RPEV(tilt[:3, 3], tilt[:3, :3], 0.7, (np.linalg.inv(Tp) @ P)[:3]), math.radians(pitch))
    assert r.t == pytest.approx(lvl[:3, 3], abs=1e-9) and np.allclose(r.R, lvl[:3, :3], atol=1e-9)
    assert r.object_t == pytest.approx((np.linalg.inv(Tl) @ P)[:3], abs=1e-9) and r.v == 0.7


def test_a_steep_goal_camera_gets_a_second_circle_looking_down(iin_env):
    """Instance-ImageNav with look_down_below_deg = -25, a goal camera pitched 39 deg down: the initial circle,
    LOOK_DOWN, a circle, LOOK_UP;
    the map does not change while the camera is tilted (the mappers read level views); the env's pitch
    follows. A level goal camera (or ImageNav) never tilts."""
    from ans_debit.agent.config import AgentConfig, InstanceConfig
    from ans_debit.agent.navigator import ANSAgent
    from ans_debit.sim.privileged import EnvPrivileged

    env, eps = iin_env
    for k, steep in ((0, True), (5, False)):
        assert (eps[k].goal_camera["pitch_deg"] < -25.0) == steep
        cfg = AgentConfig(mapper="gt", pose="gt", perception="none", instance=InstanceConfig(look_down_below_deg=-25.0))
        agent = ANSAgent(cfg, env.camera, task="instance_imagenav")
        obs, info = env.reset(seed=0, options={"episode": eps[k]})
        agent.reset(0, EnvPrivileged(env))
        acts, explored = [], []
        for _ in range(80):
            a = agent.act({s: obs[s] for s in agent.sensors})
            acts.append(a)
            explored.append(float(agent.map.explored.sum()))
            obs, _, _, _, info = env.step(a)
            assert info["pitch_deg"] == agent.pitch_deg
        n = agent.full_turn_steps
        if steep:
            assert acts[:n] == [2] * n and acts[n] == 5 and acts[n + 1 : 2 * n + 1] == [2] * n and acts[2 * n + 1] == 4
            assert explored[n + 1 : 2 * n + 1] == [explored[n]] * n  # tilted: nothing registered
        else:
            assert 4 not in acts and 5 not in acts


def test_by_default_the_agent_never_tilts(iin_env):
    from ans_debit.agent.config import AgentConfig
    from ans_debit.agent.navigator import ANSAgent
    from ans_debit.sim.privileged import EnvPrivileged

    env, eps = iin_env
    agent = ANSAgent(AgentConfig(mapper="gt", pose="gt", perception="none"), env.camera, task="instance_imagenav")
    obs, _ = env.reset(seed=0, options={"episode": eps[0]})  # pitched 39 deg down
    agent.reset(0, EnvPrivileged(env))
    acts = []
    for _ in range(45):
        acts.append(agent.act({s: obs[s] for s in agent.sensors}))
        obs, *_ = env.step(acts[-1])
    assert 4 not in acts and 5 not in acts
