import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ans_debit  # noqa: F401  (registers the environments)
from ans_debit.agent.oracle import ShortestPathAgent
from ans_debit.sim.envs import ImageNavEnv, InstanceImageNavEnv, shipped_episodes
from ans_debit.sim.motion import OdometryConfig
from ans_debit.sim.privileged import EnvPrivileged


@pytest.fixture(scope="module")
def few_episodes():
    return shipped_episodes("val")[:6]


def test_check_env_passes_both(few_episodes):
    check_env(ImageNavEnv(episodes=few_episodes), skip_render_check=True)
    check_env(InstanceImageNavEnv(episodes=shipped_episodes("val", "instance_imagenav")[:4]), skip_render_check=True)


def test_registered_with_time_limit():
    env = gym.make("ans_debit/ImageNav-v0")
    assert env.spec.max_episode_steps == 1000
    assert gym.make("ans_debit/InstanceImageNav-v0").action_space.n == 6
    env.close()


def rollout(env, seed, n=40):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    traj = [(obs["pose"].copy(), info["agent_pose"].copy(), obs["rgb"].copy())]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(int(rng.choice([1, 1, 2, 3])))
        traj.append((obs["pose"].copy(), info["agent_pose"].copy(), r))
    return traj


def test_same_seed_same_rollout(few_episodes):
    a = rollout(ImageNavEnv(episodes=few_episodes), 11)
    b = rollout(ImageNavEnv(episodes=few_episodes), 11)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            assert np.array_equal(u, v)
    c = rollout(ImageNavEnv(episodes=few_episodes), 12)
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a, c))


def test_reward_is_progress_and_stop_success(few_episodes):
    env = ImageNavEnv(episodes=few_episodes, odometry=OdometryConfig(noise_level=0.0))
    obs, info = env.reset(seed=0, options={"episode_index": 0})
    ep = few_episodes[0]
    assert np.allclose(info["agent_pose"][:2], [ep.start_position[0], ep.start_position[2]], atol=0.05)
    assert np.allclose(obs["pose"], 0.0)
    d_prev = info["geodesic_distance"]
    agent = ShortestPathAgent()
    agent.reset(0, EnvPrivileged(env))
    total = 0.0
    for _ in range(500):
        a = agent.act(obs)
        obs, r, term, trunc, info = env.step(a)
        total += r
        if term:
            break
        assert math.isclose(r, -(info["geodesic_distance"] - d_prev) - 0.01, abs_tol=1e-9)
        d_prev = info["geodesic_distance"]
    assert term and info["success"]
    assert math.isclose(r, 10.0 - 0.01)
    # noise-free odometry equals the true pose in the episode frame
    assert np.allclose(obs["pose"], np.array(env.episode_frame_pose()), atol=1e-5)


def test_stop_far_away_fails(few_episodes):
    env = ImageNavEnv(episodes=few_episodes)
    _, info = env.reset(seed=0, options={"episode_index": 2})
    assert info["geodesic_distance"] > 1.0
    _, r, term, _, info = env.step(0)
    assert term and not info["success"] and math.isclose(r, -0.01)


def test_labels_and_depth_in_info(few_episodes):
    env = ImageNavEnv(episodes=few_episodes, depth_sensor=True, info_labels=True)
    obs, info = env.reset(seed=0, options={"episode_index": 0})
    assert obs["depth"].shape == (112, 112) and obs["depth"].dtype == np.float32 and "depth" not in info
    assert env.observation_space.contains(obs)
    assert 0.0 <= info["visibility"] <= 1.0
    R = info["goal_relative_pose"]["R"]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    # teleport onto the goal pose: the goal is "here" and fully visible
    g = env.episode.goal_pose
    env.pose = type(env.pose)(g.x, g.z, g.yaw)
    env._frame = env.renderer.render_T(env._cam_T(), env.camera)
    lab = env._info()
    assert lab["visibility"] == 1.0 and np.allclose(lab["goal_relative_pose"]["t"], 0, atol=1e-9)


def test_instance_env_look_actions():
    env = InstanceImageNavEnv(episodes=shipped_episodes("val", "instance_imagenav")[:3])
    obs, info = env.reset(seed=0)
    a = obs["rgb"].copy()
    obs, *_, info = env.step(4)  # LOOK_UP
    assert info["pitch_deg"] == 30.0 and not np.array_equal(a, obs["rgb"])
    for _ in range(3):
        obs, *_, info = env.step(5)
    assert info["pitch_deg"] == -60.0
    assert obs["imagegoal"].shape == (112, 112, 3)
