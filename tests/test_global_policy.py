"""The learned ANS global policy: PPO training resumes exactly, the deployed actor is PPO's mean action, the
navigator's plug-in asks the network (and the frontier policy once the network's goal was dropped), and the
command line's errors."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from ans_debit.agent.components import load_global_policy as load_policy
from mapping.checkpoints import save_model
from planning.learned import LearnedPolicy, PolicyNet
from planning.policy_config import LearnedPolicyConfig, PolicyNetConfig

TINY = dict(n_envs=1, episode_steps=50, batch_size=2, eval_every=0, ckpt_every=1, episodes_per_scene=100)


@pytest.mark.trains
def test_training_resumed_from_its_state_repeats_the_uninterrupted_run(tmp_path, monkeypatch):
    import tempfile

    from ans_debit.training.policy import PolicyTrainConfig, train

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    train(PolicyTrainConfig(updates=2, **TINY), tmp_path / "a", show_progress=False)
    # no log folder of stable-baselines3's left in the temporary folder (torch may keep its inductor cache there)
    assert not [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("SB3-")]
    train(PolicyTrainConfig(updates=1, **TINY), tmp_path / "b", show_progress=False)
    train(PolicyTrainConfig(updates=2, **TINY), tmp_path / "b", resume=True, show_progress=False)
    a, b = load_file(str(tmp_path / "a/model.safetensors")), load_file(str(tmp_path / "b/model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows_a = (tmp_path / "a/log.csv").read_text().splitlines()
    rows_b = (tmp_path / "b/log.csv").read_text().splitlines()
    cols = rows_a[0].split(",").index("train_coverage") + 1  # the timing columns differ
    assert [r.split(",")[:cols] for r in rows_a] == [r.split(",")[:cols] for r in rows_b]
    # the weights moved: PPO did update
    init = PolicyNet(load_policy(tmp_path / "a").config).state_dict()
    assert any(not torch.equal(init[k], a[k]) for k in a)
    # train export of the last state gives the run's own final actor, with its card data
    from ans_debit.training.policy import export

    res = export(tmp_path / "b", tmp_path / "x.safetensors")
    x = load_file(str(tmp_path / "x.safetensors"))
    assert res["updates"] == 2 and all(torch.equal(a[k], x[k]) for k in a)
    card = json.loads((tmp_path / "x.json").read_text())
    assert card["kind"] == "global-policy" and card["env_steps"] == 2 * 50 and card["train_seconds"] > 0
    # other settings than the run's are refused on --resume (only --updates may change)
    from ans_debit.base.errors import UserError

    with pytest.raises(UserError, match="lr"):
        train(PolicyTrainConfig(updates=3, **{**TINY, "lr": 2.5e-4}), tmp_path / "b", resume=True, show_progress=False)


@pytest.mark.trains
def test_the_deployed_actor_is_ppos_mean_action():
    from ans_debit.sim.explore_env import ExploreEnvConfig, MapExploreEnv
    from ans_debit.training.policy import PolicyTrainConfig, build, deployed, net_config

    model, wrappers = build(PolicyTrainConfig(**TINY))
    with torch.no_grad():  # make the mean action depend on the input
        for p in model.policy.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    env = MapExploreEnv(ExploreEnvConfig(scenes=("procedural:v1/10000",), max_steps=50))
    obs, _ = env.reset(seed=1)
    env.step(np.array([0.4, -0.3], np.float32))
    obs = env._obs()
    net = deployed(model, net_config(env.config))
    want, _ = model.predict(obs, deterministic=True)
    assert np.allclose(net.act(obs), np.clip(want, -1, 1), atol=1e-6)
    other = {"map": np.zeros_like(obs["map"]), "heading": obs["heading"]}
    assert not np.allclose(net.act(other), net.act(obs))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    net = PolicyNet(PolicyNetConfig(feature_norm=True))  # what train policy builds
    with torch.no_grad():
        net.action.bias[:] = torch.tensor([0.25, -0.25])
    path = tmp_path_factory.mktemp("policy") / "p.safetensors"
    save_model(net, "global-policy", path)
    return path


def test_checkpoint_round_trip_and_wrong_kind_refused(checkpoint, tmp_path):
    from perception.checkpoints import CheckpointError

    b = load_policy(checkpoint)
    assert b.config.feature_norm
    obs = {"map": np.random.default_rng(0).random((8, 64, 64)).astype(np.float32), "heading": np.array([0.0, 1.0])}
    torch.manual_seed(0)
    a = PolicyNet(PolicyNetConfig(feature_norm=True))
    with torch.no_grad():
        a.action.bias[:] = torch.tensor([0.25, -0.25])
    assert np.array_equal(a.act(obs), b.act(obs))
    doc = json.loads(checkpoint.with_suffix(".json").read_text())
    doc["kind"] = "mapper"
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(checkpoint.read_bytes())
    bad.with_suffix(".json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="not a global-policy model"):
        load_policy(bad)


def test_the_plugin_asks_the_network_and_gives_way_to_the_frontier_policy_on_a_dropped_goal(checkpoint):
    from ans_debit.sim.explore_env import goal_cell, policy_observation
    from mapping.frames import Pose2D
    from mapping.global_map import GlobalMap, MapConfig

    gmap = GlobalMap.centred(MapConfig())
    gmap.data[1, 200:280, 200:280] = 1.0  # explored square around the start, walls on two sides
    gmap.data[0, 200:280, 200] = 1.0
    gmap.data[0, 200, 200:280] = 1.0
    pose = Pose2D(0.0, 0.0, 0.0)
    gmap.mark_agent(pose)
    pol = LearnedPolicy(load_policy(checkpoint), LearnedPolicyConfig(), 0.05)
    with pytest.raises(RuntimeError, match="observe"):
        pol(gmap.obstacle, gmap.explored, (240, 240))
    pol.observe(gmap, pose)
    g = pol(gmap.obstacle, gmap.explored, (240, 240))
    a = pol.net.act(policy_observation(gmap, pose))
    assert g == goal_cell(a, (240, 240), gmap.spec, pol.net.config.goal_range_m) and pol.fallbacks == 0
    pol.forget_goal(failed=True)
    g2 = pol(gmap.obstacle, gmap.explored, (240, 240))  # the same map: the network's goal again -> frontier's
    assert pol.fallbacks == 1 and g2 != g and g2 is not None
    assert gmap.explored[g2] > 0.5  # a frontier cell
    pol.forget_goal(failed=True)  # the frontier policy's goal, dropped: it must let go of it as well
    assert pol.fallback.goal is None and g2 in pol.fallback.blacklist
    g3 = pol(gmap.obstacle, gmap.explored, (240, 240))
    assert g3 is None or math.hypot(g3[0] - g2[0], g3[1] - g2[1]) > LearnedPolicyConfig().blacklist_radius_cells
    pol.reset()
    assert pol(gmap.obstacle, gmap.explored, (240, 240)) == g


def test_the_frontier_policy_never_keeps_a_goal_that_was_blacklisted_behind_its_back():
    """A diagonal frontier: its cells 12-14 cells from the goal lie outside the blacklist's circle but inside
    the keep rule's square, so a kept goal blacklisted without forget_goal (as the learned policy's fallback
    was) came back at every call, and the agent turned on the spot for the rest of the episode."""
    from planning.frontier import FrontierConfig, FrontierPolicy

    rows, cols = np.mgrid[0:300, 0:300]
    explored = (rows + cols < 300).astype(np.float32)  # one frontier: the diagonal r + c = 299
    obstacle = np.zeros_like(explored)
    fp = FrontierPolicy(FrontierConfig(), 0.05)
    g = (60, 221)  # 12.7 cells from the diagonal: outside the 12-cell blacklist circle, inside the keep square
    fp.goal = g
    fp.blacklist.append(g)
    g2 = fp(obstacle, explored, (100, 100))
    assert g2 is not None and math.hypot(g2[0] - g[0], g2[1] - g[1]) > FrontierConfig().blacklist_radius_cells, g2
    assert g2[0] + g2[1] == 299


def test_the_navigator_runs_with_the_learned_policy_and_its_goals_are_the_networks(checkpoint, monkeypatch):
    from ans_debit.agent.config import AgentConfig
    from ans_debit.agent.navigator import ANSAgent
    from ans_debit.runs.episode_sets import stratified_order
    from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
    from ans_debit.sim.privileged import EnvPrivileged

    eps = stratified_order(shipped_episodes("val"))[:1]
    cfg = AgentConfig(
        mapper="depth",
        pose="gt",
        perception="none",
        policy="learned",
        policy_net=LearnedPolicyConfig(checkpoint=str(checkpoint)),
    )
    env = ImageNavEnv(episodes=eps, depth_sensor=True)
    agent = ANSAgent(cfg)
    obs, info = env.reset(seed=0, options={"episode_index": 0})
    agent.reset(0, EnvPrivileged(env))
    from ans_debit.sim.explore_env import goal_cell

    pol = agent.policy
    asked = []
    act = pol.net.act

    def recording_act(o, rng=None):  # what the network saw and answered, and where the agent was then
        a = act(o, rng)
        s = pol._map.spec
        cell = s.world_to_cell(pol._pose.x, pol._pose.z)
        asked.append(goal_cell(a, cell, s, pol.net.config.goal_range_m))
        return a

    monkeypatch.setattr(pol.net, "act", recording_act)  # the network is shared: undone after the test
    checked = 0
    for _ in range(120):
        n = len(asked)
        obs, _, term, _, info = env.step(agent.act({k: obs[k] for k in agent.sensors}))
        if len(asked) > n and pol.fallbacks == 0 and not agent.revisiting:
            assert agent.ltg == asked[-1]  # the long-term goal is the network's answer
            checked += 1
        assert not term  # never sees the goal: it only explores
    assert checked >= 4  # a decision every 25 steps (and after each arrival)
    moved = np.hypot(*(np.array(agent.trajectory[-1]) - np.array(agent.trajectory[0])))
    assert moved > 0.5


def test_eval_exploration_refuses_an_unknown_policy_in_one_line():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "ans_debit.cli",
            "eval",
            "exploration",
            "--scenes",
            "procedural:v1/5",
            "--policies",
            "x",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0 and "--policies" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(
        [sys.executable, "-m", "ans_debit.cli", "train", "policy", "--episode-steps", "60", "--out", "/nonexistent/x"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0 and "multiple of 25" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("mapper,pose,perception", [("learned", "corrected", "debit"), ("gt", "odometry", "oracle")])
def test_the_learned_policy_plugs_into_other_components(checkpoint, mapper, pose, perception):
    from ans_debit.agent.config import AgentConfig
    from ans_debit.agent.navigator import ANSAgent
    from ans_debit.runs.episode_sets import stratified_order
    from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
    from ans_debit.sim.privileged import EnvPrivileged

    ep = stratified_order(shipped_episodes("val"))[2:3]
    cfg = AgentConfig(
        mapper=mapper,
        pose=pose,
        perception=perception,
        policy="learned",
        policy_net=LearnedPolicyConfig(checkpoint=str(checkpoint)),
        initial_spin=False,
    )
    env = ImageNavEnv(episodes=ep, depth_sensor=mapper != "learned")
    agent = ANSAgent(cfg)
    obs, _ = env.reset(seed=1, options={"episode_index": 0})
    agent.reset(1, EnvPrivileged(env))
    for _ in range(30):
        obs, *_ = env.step(agent.act({k: obs[k] for k in agent.sensors}))
    assert agent.policy.last_action is not None and agent.ltg is not None


def test_the_shipped_policy_loads_with_its_card_and_acts_inside_the_action_square():
    from planning.learned import SHIPPED

    net = load_policy(None)
    card = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert card["kind"] == "global-policy" and card["commands"] and card["updates"] >= 1
    assert (SHIPPED.parent / "MODEL_CARD.md").is_file()
    assert SHIPPED.stat().st_size < 20e6
    rng = np.random.default_rng(0)
    obs = {"map": (rng.random((8, 64, 64)) > 0.7).astype(np.float32), "heading": np.array([0.0, 1.0], np.float32)}
    a = net.act(obs)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    assert np.array_equal(net.act(obs, np.random.default_rng(3)), net.act(obs, np.random.default_rng(3)))


def test_init_starts_the_actor_from_a_checkpoint(checkpoint):
    from ans_debit.base.errors import UserError
    from ans_debit.training.policy import PolicyTrainConfig, build, deployed, env_config, load_actor, net_config

    cfg = PolicyTrainConfig(**TINY)
    model, _ = build(cfg)
    load_actor(model, str(checkpoint))
    got = deployed(model, net_config(env_config(cfg))).state_dict()
    want = load_policy(checkpoint).state_dict()
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
    with pytest.raises(UserError, match="--init"):
        load_actor(model, str(checkpoint.with_name("missing.safetensors")))
    old = checkpoint.with_name("no-norm.safetensors")  # a checkpoint of another network: refused, not half-loaded
    save_model(PolicyNet(PolicyNetConfig()), "global-policy", old)
    with pytest.raises(UserError, match="feature_norm"):
        load_actor(model, str(old))


def test_the_policy_sees_obstacles_only_where_the_map_is_explored():
    """The oracle mapper writes the scene's whole obstacle map; the policy was trained on maps whose obstacles
    lie inside what was seen, so an obstacle outside the explored cells must not reach its input."""
    from mapping.frames import GridSpec, Pose2D
    from mapping.global_map import GlobalMap
    from planning.policy_obs import policy_observation

    gm = GlobalMap(GridSpec(rows=256, cols=256, resolution_m=0.05, origin_x=-6.4, origin_z=-6.4))
    gm.data[1, 100:156, 100:156] = 1.0  # explored: a 2.8 m square around the agent (cell 128, 128)
    gm.data[0, 120, 100:156] = 1.0  # a seen wall inside it
    gm.data[0, 30, :] = 1.0  # a wall far outside it, unseen
    obs = policy_observation(gm, Pose2D(0.0, 0.0, 0.0), cells=64, local_res_m=0.10, global_res_m=0.40)
    # the global window: 512 map cells centred on cell 128 (rows -128..383), 8 map cells per window cell
    want = np.zeros((64, 64), np.float32)
    want[(120 + 128) // 8, (100 + 128) // 8 : (155 + 128) // 8 + 1] = 1.0
    assert np.array_equal(obs["map"][4], want)
    assert obs["map"][5].sum() > 0 and gm.data[0, 30].sum() == 256, "the navigator's own map was changed"


def test_actor_and_critic_have_their_own_encoders_unless_shared():
    from ans_debit.training.policy import PolicyTrainConfig, build, policy_tensors

    model, _ = build(PolicyTrainConfig(**TINY))
    p = model.policy
    assert p.pi_features_extractor is not p.vf_features_extractor
    assert any(k.startswith("vf_features_extractor.") for k in policy_tensors(model))
    shared, _ = build(PolicyTrainConfig(**TINY, share_extractor=True))
    assert shared.policy.pi_features_extractor is shared.policy.vf_features_extractor
    assert not any(k.startswith(("vf_features_extractor.", "pi_features_extractor.")) for k in policy_tensors(shared))


def test_a_log_gaining_a_column_keeps_its_rows(tmp_path):
    import csv

    from ans_debit.training.policy import _append

    f = tmp_path / "eval.csv"
    _append(f, {"update": 10, "coverage_500": 0.5})
    _append(f, {"update": 20, "coverage_500": 0.6, "action_spread": 0.2})
    _append(f, {"update": 30, "coverage_500": 0.7, "action_spread": 0.3})
    rows = list(csv.DictReader(f.open()))
    assert [(r["update"], r["coverage_500"], r["action_spread"]) for r in rows] == [
        ("10", "0.5", ""),
        ("20", "0.6", "0.2"),
        ("30", "0.7", "0.3"),
    ]


def test_the_shipped_policy_s_goal_depends_on_the_map():
    """A collapsed actor (one goal offset whatever it sees: what a shared encoder did to the first PPO run)
    passes every shape check; its mean actions over real observations of different apartments must spread."""
    from ans_debit.sim.explore_env import ExploreEnvConfig, MapExploreEnv
    from ans_debit.training.policy import action_spread

    net = load_policy(None)
    env = MapExploreEnv(ExploreEnvConfig(max_steps=100))
    rng = np.random.default_rng(0)
    actions = []
    for seed, scene in ((1, "procedural:v1/10000"), (2, "procedural:v1/10005"), (3, "procedural:v1/10009")):
        obs, _ = env.reset(seed=seed, options={"scene": scene})
        for _ in range(3):
            actions.append(net.act(obs))
            obs, *_ = env.step(rng.uniform(-1, 1, 2))
    assert action_spread(actions) > 0.05, np.round(actions, 3)


def test_a_run_written_before_the_encoder_settings_resumes_only_as_it_was_built(tmp_path):
    """Runs begun before share_extractor / feature_norm existed shared one encoder without layer norms; a
    resume with today's defaults would build another network and must say so instead of loading half of it."""
    from dataclasses import asdict

    from ans_debit.base.errors import UserError
    from ans_debit.training.policy import PolicyTrainConfig, train

    old = asdict(PolicyTrainConfig(updates=2, **TINY))
    del old["share_extractor"], old["feature_norm"]
    (tmp_path / "run").mkdir()
    (tmp_path / "run/config.json").write_text(json.dumps(old))
    with pytest.raises(UserError, match="feature_norm, share_extractor"):
        train(PolicyTrainConfig(updates=3, **TINY), tmp_path / "run", resume=True, show_progress=False)
