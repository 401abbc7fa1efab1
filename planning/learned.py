"""The learned ANS global policy: a network from the map to a long-term goal, and its navigator plug-in.

Active Neural SLAM's global policy reads an 8-channel map (obstacle, explored, current location, visited of a
local and of a global window around the agent) and the agent's heading, and outputs a long-term goal, every
25 steps; it is trained with PPO, reward = newly explored area (``ans_debit.training.policy``, on the
map-level environment ``ans_debit.sim.explore_env``). Here:

- ``MapEncoder``: four 3 x 3 convolutions (stride 1, each but the last followed by a 2 x 2 max-pool; no
  strided 1 x 1 convolution, which the suite's convolution audit refuses), a linear layer, the heading
  (sin, cos) concatenated, a second linear layer (each linear layer with a layer norm before its ReLU where
  ``PolicyNetConfig.feature_norm``): ``features`` values;
- ``PolicyNet``: the encoder, the actor's hidden layer (tanh, as stable-baselines3's ``mlp_extractor``) and
  its mean action in [-1, 1]^2 and PPO's log standard deviation (the deployed policy takes the mean, or with
  ``agent.policy_net.sample`` draws from the Gaussian with the episode's seeded generator, as in training);
- ``LearnedPolicy``: the navigator's ``GlobalPolicy`` (``planning.frontier``): the goal of the network's
  action (``planning.policy_obs.goal_cell``: offsets of ``action * goal_range_m`` from the agent),
  unless that goal lies within ``blacklist_radius_cells`` of a goal the navigator already dropped (reached or
  unreachable) in this episode: then the frontier policy's goal (which the network would otherwise ask for
  again and again on an unchanged map). Without any frontier left and a dropped goal it returns None, as the
  frontier policy does (the navigator then revisits).

Checkpoints: ``NAME.safetensors`` + ``NAME.json`` (``mapping.checkpoints.save_model``; kind ``global-policy``),
nothing unpickled; ``ans_debit.agent.components.global_policy_model`` loads one. The shipped one is
``planning/weights/global-policy.safetensors`` (``WEIGHTS``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .frontier import FrontierConfig, FrontierPolicy
from .policy_config import LearnedPolicyConfig, PolicyNetConfig
from .policy_obs import goal_cell, policy_observation

WEIGHTS = Path(__file__).resolve().parent / "weights"
KIND = "global-policy"
SHIPPED = WEIGHTS / "global-policy.safetensors"


class MapEncoder(nn.Module):
    """(map (B, 8, G, G), heading (B, 2)) -> features (B, F) (module docstring)."""

    def __init__(self, config: PolicyNetConfig):
        super().__init__()
        w = tuple(int(x) for x in config.widths)
        layers: list[nn.Module] = []
        cin = config.channels
        for i, cout in enumerate(w):
            layers += [nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU()]
            if i < 3:
                layers.append(nn.MaxPool2d(2))
            cin = cout
        self.conv = nn.Sequential(*layers)
        flat = w[-1] * (config.cells // 8) ** 2
        F = config.features
        norm = (lambda: [nn.LayerNorm(F)]) if config.feature_norm else (lambda: [])
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(flat, F), *norm(), nn.ReLU())
        self.joint = nn.Sequential(nn.Linear(F + 2, F), *norm(), nn.ReLU())
        self.features = config.features

    def forward(self, obs: dict) -> torch.Tensor:
        x = self.fc(self.conv(obs["map"]))
        return self.joint(torch.cat([x, obs["heading"]], 1))


class PolicyNet(nn.Module):
    """The deployed actor: encoder, hidden layer, mean action (module docstring)."""

    def __init__(self, config: PolicyNetConfig):
        super().__init__()
        self.config = config.check()
        self.encoder = MapEncoder(config)
        self.pi = nn.Sequential(nn.Linear(config.features, config.hidden), nn.Tanh())
        self.action = nn.Linear(config.hidden, 2)
        self.log_std = nn.Parameter(torch.zeros(2))
        """PPO's state-independent log standard deviation of the Gaussian policy."""

    def forward(self, obs: dict) -> torch.Tensor:
        return self.action(self.pi(self.encoder(obs)))

    def act(self, obs: dict, rng: np.random.Generator | None = None) -> np.ndarray:
        """The mean action of one observation (numpy arrays), or with ``rng`` a draw of the Gaussian policy
        (as PPO acts while training), clipped to [-1, 1]^2."""
        with torch.no_grad():
            t = {k: torch.from_numpy(np.asarray(v, np.float32)[None]) for k, v in obs.items()}
            a = self(t)[0].numpy().astype(np.float64)
        if rng is not None:
            a = a + np.exp(self.log_std.detach().numpy().astype(np.float64)) * rng.standard_normal(2)
        return np.clip(a, -1.0, 1.0)


class LearnedPolicy:
    """``GlobalPolicy`` of the learned network (module docstring). The navigator hands it its map and pose
    belief (``observe``) before each call."""

    def __init__(
        self,
        net: PolicyNet,
        config: LearnedPolicyConfig | None = None,
        resolution_m: float = 0.05,
        rng: np.random.Generator | None = None,
    ):
        """``net``: the network (``ans_debit.agent.components.global_policy_model`` loads a checkpoint's);
        ``rng``: the episode's generator, for ``config.sample``."""
        config = config or LearnedPolicyConfig()
        if config.sample and rng is None:
            raise ValueError("agent.policy_net.sample needs a seeded generator")
        self.rng = rng if config.sample else None
        if config.threads:
            torch.set_num_threads(config.threads)
        self.config = config
        self.net = net
        self.resolution_m = resolution_m
        self.fallback = FrontierPolicy(
            FrontierConfig(blacklist_radius_cells=config.blacklist_radius_cells), resolution_m
        )
        self._map, self._pose = None, None
        self.reset()

    def reset(self) -> None:
        self.goal: tuple[int, int] | None = None
        self.dropped: list[tuple[int, int]] = []
        self.last_frontiers = None
        self.last_action: np.ndarray | None = None
        self.fallbacks = 0
        """Calls answered by the frontier policy (the network's goal had been dropped)."""
        self.fallback.reset()

    def shift(self, top: int, left: int) -> None:
        if self.goal is not None:
            self.goal = (self.goal[0] + top, self.goal[1] + left)
        self.dropped = [(r + top, c + left) for r, c in self.dropped]
        self.fallback.shift(top, left)

    def forget_goal(self, failed: bool = True) -> None:
        if self.goal is not None:
            self.dropped.append(self.goal)
            if self.fallback.goal == self.goal:  # the frontier policy's goal: it must let go of it too
                self.fallback.forget_goal(failed=True)
            else:
                self.fallback.blacklist.append(self.goal)
        self.goal = None

    def observe(self, gmap, pose) -> None:
        """The navigator's map (``mapping.global_map.GlobalMap``) and pose belief for the next call."""
        self._map, self._pose = gmap, pose

    def observation(self) -> dict:
        c = self.net.config
        return policy_observation(self._map, self._pose, c.cells, c.local_res_m, c.global_res_m)

    def __call__(
        self, obstacle: np.ndarray, explored: np.ndarray, agent_cell: tuple[int, int]
    ) -> tuple[int, int] | None:
        if self._map is None:
            raise RuntimeError("LearnedPolicy needs the navigator's map: call observe(map, pose) first")
        a = self.net.act(self.observation(), self.rng)
        self.last_action = a
        cell = goal_cell(a, agent_cell, self._map.spec, self.net.config.goal_range_m)
        R = self.config.blacklist_radius_cells
        if any(math.hypot(cell[0] - r, cell[1] - c) <= R for r, c in self.dropped):
            self.fallbacks += 1
            cell = self.fallback(obstacle, explored, agent_cell)
            self.last_frontiers = self.fallback.last_frontiers
        self.goal = cell
        return cell
