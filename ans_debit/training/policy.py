"""``ans-debit train policy``: ANS's global policy trained with PPO (stable-baselines3) on the map-level
exploration environment (``ans_debit.sim.explore_env``); ``ans-debit eval exploration``: coverage of the
learned, frontier and random-goal policies on a scene set.

Why stable-baselines3: a maintained, tested PPO (clipped objective, GAE, value loss, minibatch epochs) whose
rollout and update code is small enough to make resumable exactly; the project supplies the environment, the
network (``planning.learned.MapEncoder`` as its features extractor, stable-baselines3's actor and critic
heads on top) and the seeding.

Seeding. Environment i's k-th episode is drawn from (seed, i, k) alone (``EpisodeSeeds``): its scene (a new
one every ``episodes_per_scene`` episodes: (seed, i, k // episodes_per_scene)), start and noise. An update
collects ``n_envs`` whole episodes (``n_steps`` = the episode's decisions), so every update starts on fresh
episodes and the run's state at an update boundary is the networks, the optimiser, the random generators
(torch, numpy, python) and the episode counters: ``state.safetensors`` (+ ``.json``), written every
``ckpt_every`` updates; ``--resume`` continues from it and repeats the uninterrupted run exactly.

Run directory (``--out``): ``config.json``, ``log.csv`` (per update: mean return, mean final coverage of
the update's episodes, environment steps/s, updates/s), ``eval.csv`` (every ``eval_every`` updates: the
mean-action policy on fixed held-out episodes of val apartments: explored m^2 and coverage at 250 / 500
steps), ``curve.png`` (coverage against environment steps), ``state.safetensors``, ``model.safetensors`` +
``model.json`` (the deployed actor, ``planning.learned.PolicyNet``), ``commands.txt``.
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..base.errors import UserError
from ..sim.explore_env import ExploreEnvConfig, MapExploreEnv


@dataclass(frozen=True)
class PolicyTrainConfig:
    """``train policy`` (module docstring)."""

    seed: int = 0
    updates: int = 200
    """PPO updates (each: ``n_envs`` episodes, then ``n_epochs`` passes over them)."""
    n_envs: int = 4
    episode_steps: int = 500
    """Low-level steps per training episode (decisions: / 25)."""
    episodes_per_scene: int = 4
    v2_share: float = 0.0
    """Share of the training scenes drawn from generator v2 (``sim.procedural_v2``)."""
    lr: float = 1e-3
    """With ``n_epochs`` 8: the recipe A/B's winner (``docs/global-policy.md``: 2.5e-4 and 4 epochs learned slower
    and its actor's goals depended on the map far less)."""
    n_epochs: int = 8
    batch_size: int = 40
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    log_std_init: float = -0.5
    share_extractor: bool = False
    """One map encoder for the actor and the critic (stable-baselines3's default). Off: each has its own. A
    shared encoder is pulled by the value loss (returns of tens of m^2) until its features saturate the actor's
    tanh layer, and the actor's mean action stops depending on the map: the first run (update 125) ended with
    one constant goal offset for every observation."""
    feature_norm: bool = True
    """Layer norms in the map encoder (``PolicyNetConfig.feature_norm``). Off, the second run (own encoders)
    collapsed too: the actor's features grew fivefold in 20 updates and its actions' spread over the held-out
    decisions fell from 0.033 to 0.007."""
    eval_every: int = 10
    """Updates between held-out evaluations (0: none)."""
    eval_scenes: int = 4
    """First val apartments of the held-out evaluation..."""
    eval_starts: int = 2
    """...times this many starts each."""
    ckpt_every: int = 5
    threads: int = 1
    init: str = ""
    """Start the actor from this global-policy checkpoint (the critic starts fresh); empty: from scratch."""

    def check(self) -> PolicyTrainConfig:
        if self.episode_steps % 25:
            raise UserError(f"--episode-steps {self.episode_steps} is not a multiple of 25 (the decision period)")
        if self.n_envs < 1 or self.updates < 1:
            raise UserError("--n-envs and --updates must be at least 1")
        if (self.n_envs * self.episode_steps // 25) % self.batch_size:
            raise UserError(
                f"--batch-size {self.batch_size} does not divide the {self.n_envs * self.episode_steps // 25} "
                "decisions of an update (n_envs x episode_steps / 25)"
            )
        if not 0.0 <= self.v2_share <= 1.0:
            raise UserError(f"--v2-share {self.v2_share} is outside [0, 1]")
        return self


LEGACY = {"share_extractor": True, "feature_norm": False}
"""What a run written before a setting existed did (``--resume`` compares a run's settings with these)."""


def derive(*keys: int) -> int:
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0])


def training_scene(seed: int, env_index: int, block: int, v2_share: float) -> str:
    """The training apartment of (seed, env, block of episodes): v1's train split, or v2's with ``v2_share``."""
    from ..sim.scenes import split_scene_ids

    rng = np.random.default_rng(derive(seed, env_index, block, 7))
    version = "v2" if rng.random() < v2_share else "v1"
    ids = split_scene_ids("train", version)
    return ids[int(rng.integers(len(ids)))]


class EpisodeSeeds(gym.Wrapper):
    """Episode k of environment ``index`` comes from (seed, index, k) alone (module docstring); the final
    ``info`` of every finished episode is kept in ``finished``."""

    def __init__(self, env: MapExploreEnv, seed: int, index: int, v2_share: float, start_episode: int = 0):
        super().__init__(env)
        self.seed_, self.index, self.v2_share = seed, index, v2_share
        self.episode = start_episode
        self.finished: list[dict] = []

    def reset(self, *, seed=None, options=None):
        k = self.episode
        self.episode += 1
        block = k // self.env.unwrapped.config.episodes_per_scene
        scene = training_scene(self.seed_, self.index, block, self.v2_share)
        return self.env.reset(seed=derive(self.seed_, self.index, k), options={"scene": scene})

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        if term or trunc:
            self.finished.append(info)
        return obs, r, term, trunc, info


def env_config(cfg: PolicyTrainConfig) -> ExploreEnvConfig:
    return ExploreEnvConfig(max_steps=cfg.episode_steps, episodes_per_scene=cfg.episodes_per_scene)


def _extractor_class():
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    from planning.learned import MapEncoder
    from planning.policy_config import PolicyNetConfig

    class SB3MapEncoder(BaseFeaturesExtractor):
        """``MapEncoder`` as stable-baselines3's features extractor."""

        def __init__(self, observation_space, net: dict):
            cfg = PolicyNetConfig(**net)
            super().__init__(observation_space, cfg.features)
            self.encoder_config = cfg
            self.encoder = MapEncoder(cfg)

        def forward(self, obs) -> torch.Tensor:
            return self.encoder(obs)

    return SB3MapEncoder


def net_config(env_cfg: ExploreEnvConfig, feature_norm: bool = True):
    from planning.policy_config import PolicyNetConfig

    return PolicyNetConfig(
        feature_norm=feature_norm,
        cells=env_cfg.local_cells,
        local_res_m=env_cfg.local_res_m,
        global_res_m=env_cfg.global_res_m,
        goal_range_m=env_cfg.goal_range_m,
        steps_per_goal=env_cfg.steps_per_goal,
    )


def build(cfg: PolicyTrainConfig, start_episodes: list[int] | None = None):
    """(PPO model, the wrappers): a fresh model seeded by ``cfg.seed`` over ``n_envs`` seeded environments."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(cfg.threads)
    ecfg = env_config(cfg)
    wrappers = [
        EpisodeSeeds(MapExploreEnv(ecfg), cfg.seed, i, cfg.v2_share, (start_episodes or [0] * cfg.n_envs)[i])
        for i in range(cfg.n_envs)
    ]
    venv = DummyVecEnv([(lambda w=w: w) for w in wrappers])
    ncfg = net_config(ecfg, cfg.feature_norm)
    net = {k: v for k, v in asdict(ncfg).items()}
    model = PPO(
        "MultiInputPolicy",
        venv,
        learning_rate=cfg.lr,
        n_steps=cfg.episode_steps // ecfg.steps_per_goal,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef,
        max_grad_norm=cfg.max_grad_norm,
        policy_kwargs={
            "features_extractor_class": _extractor_class(),
            "features_extractor_kwargs": {"net": net},
            "net_arch": {"pi": [ncfg.hidden], "vf": [ncfg.hidden]},
            "log_std_init": cfg.log_std_init,
            "share_features_extractor": cfg.share_extractor,
        },
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )
    from stable_baselines3.common.logger import Logger

    # no outputs: stable-baselines3's own default makes a folder in /tmp (SB3-<time>) at every learn()
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model, wrappers


def aliases(model) -> tuple[str, ...]:
    """Prefixes of the policy's state-dict keys that name a module stored under another key too:
    ``pi_features_extractor`` is always ``features_extractor``; ``vf_features_extractor`` is too when shared."""
    if model.policy.share_features_extractor:
        return ("pi_features_extractor.", "vf_features_extractor.")
    return ("pi_features_extractor.",)


def policy_tensors(model) -> dict:
    """The policy's tensors, each module once."""
    skip = aliases(model)
    return {k: v.detach().clone().contiguous() for k, v in model.policy.state_dict().items() if not k.startswith(skip)}


def deployed(model, ncfg):
    """``planning.learned.PolicyNet`` with the actor's weights of a PPO model."""
    from planning.learned import PolicyNet

    net = PolicyNet(ncfg)
    sd = model.policy.state_dict()
    mapping = {}
    for k in net.state_dict():
        if k.startswith("encoder."):
            mapping[k] = "features_extractor." + k
        elif k.startswith("pi."):
            mapping[k] = "mlp_extractor.policy_net." + k[len("pi.") :]
        elif k.startswith("action."):
            mapping[k] = "action_net." + k[len("action.") :]
        elif k == "log_std":
            mapping[k] = "log_std"
    net.load_state_dict({k: sd[v].detach().clone() for k, v in mapping.items()})
    return net.eval()


def load_actor(model, path: str) -> None:
    """The deployed actor of a global-policy checkpoint into a PPO model (the reverse of ``deployed``)."""
    import torch

    from perception.checkpoints import CheckpointError

    from ..agent.components import load_global_policy

    try:
        net = load_global_policy(path)
    except CheckpointError as e:
        raise UserError(f"--init: {e}") from None
    mine = json.loads(json.dumps(asdict(model.policy.features_extractor.encoder_config)))  # tuples as lists
    theirs = json.loads(json.dumps(asdict(net.config)))
    diff = sorted(k for k in mine if mine[k] != theirs.get(k))
    if diff:
        raise UserError(
            f"--init: '{path}' is another network ({', '.join(f'{k} {theirs.get(k)} vs {mine[k]}' for k in diff)}); "
            "train with its settings"
        )
    sd = {}
    for k, v in net.state_dict().items():
        if k.startswith("encoder."):
            sd["features_extractor." + k] = v
        elif k.startswith("pi."):
            sd["mlp_extractor.policy_net." + k[len("pi.") :]] = v
        elif k.startswith("action."):
            sd["action_net." + k[len("action.") :]] = v
        elif k == "log_std":
            sd["log_std"] = v
    own = model.policy.state_dict()
    bad = [k for k, v in sd.items() if k not in own or tuple(own[k].shape) != tuple(v.shape)]
    if bad:
        raise UserError(f"--init: '{path}' does not fit this run's network ({bad[0]}); train with its settings")
    with torch.no_grad():
        model.policy.load_state_dict({**own, **sd})


# ------------------------------------------------------------------------------------------ state
def save_state(path: Path, model, wrappers, update: int, extra: dict) -> None:
    import torch
    from safetensors.torch import save_file

    from ..base.rundir import atomic_write_text, dumps

    t = {"policy." + k: v for k, v in policy_tensors(model).items()}
    opt = model.policy.optimizer.state_dict()
    for idx, st in opt["state"].items():
        for name, v in st.items():
            t[f"opt.{idx}.{name}"] = torch.as_tensor(v).clone().contiguous()
    t["rng.torch"] = torch.get_rng_state().clone()
    np_state = np.random.get_state()
    t["rng.numpy.keys"] = torch.from_numpy(np.asarray(np_state[1], np.int64))
    tmp = path.with_name(path.name + ".tmp")
    save_file(t, str(tmp))
    meta = {
        "update": update,
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "episodes": [w.episode for w in wrappers],
        "opt_groups": opt["param_groups"],
        "numpy": [np_state[0], int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": _py_state(),
        **extra,
    }
    atomic_write_text(path.with_name(path.name + ".json"), dumps(meta, indent=1) + "\n")
    tmp.replace(path)


def _py_state() -> list:
    v, s, g = random.getstate()
    return [v, list(s), g]


def load_state(path: Path, model, wrappers) -> dict:
    import torch
    from safetensors.torch import load_file

    t = load_file(str(path))
    meta = json.loads(path.with_name(path.name + ".json").read_text())
    pol = {k[len("policy.") :]: v for k, v in t.items() if k.startswith("policy.")}
    missing, unexpected = model.policy.load_state_dict(pol, strict=False)
    missing = [k for k in missing if not k.startswith(aliases(model))]
    if missing or unexpected:
        raise UserError(
            f"'{path}' does not match this run's policy (missing {missing[:1]}, unexpected {unexpected[:1]})"
        )
    opt = model.policy.optimizer.state_dict()
    state: dict = {}
    for k, v in t.items():
        if k.startswith("opt."):
            _, idx, name = k.split(".", 2)
            state.setdefault(int(idx), {})[name] = v
    opt["state"] = state
    opt["param_groups"] = meta["opt_groups"]
    model.policy.optimizer.load_state_dict(opt)
    torch.set_rng_state(t["rng.torch"])
    n = meta["numpy"]
    np.random.set_state((n[0], t["rng.numpy.keys"].numpy().astype(np.uint32), n[1], n[2], n[3]))
    v, s, g = meta["python"]
    random.setstate((v, tuple(s), g))
    model.num_timesteps = meta["num_timesteps"]
    model._n_updates = meta["n_updates"]
    for w, k in zip(wrappers, meta["episodes"]):
        w.episode = k - 1  # the episode in progress at the boundary is reset again by learn()
    model._last_obs = None
    return meta


# ----------------------------------------------------------------------------------- evaluation
def eval_episodes(n_scenes: int, starts: int, version: str = "v1", split: str = "val") -> list[tuple[str, int]]:
    """Fixed held-out (scene, seed) pairs: the first ``n_scenes`` apartments of a split, ``starts`` seeds each."""
    from ..sim.scenes import split_scene_ids

    ids = split_scene_ids(split, version)[:n_scenes]
    return [(s, derive(12345, i, j)) for i, s in enumerate(ids) for j in range(starts)]


def rollout(env: MapExploreEnv, choose, scene: str, seed: int, marks=(250, 500, 1000)) -> dict:
    """One exploration episode; ``choose(env) -> action`` each decision. Explored m^2 and coverage at each
    step count of ``marks`` within the episode's length."""
    env.reset(seed=seed, options={"scene": scene})
    out: dict = {"scene": scene, "seed": seed}
    done = False
    while not done:
        _, _, term, trunc, info = env.step(choose(env))
        done = term or trunc
        if info["steps"] in marks:
            out[f"explored_m2_{info['steps']}"] = round(info["explored_m2"], 3)
            out[f"coverage_{info['steps']}"] = round(info["coverage"], 4)
    out["collisions"] = info["collisions"]
    return out


def learned_chooser(net, rng: np.random.Generator | None = None):
    """The network's mean action, or with ``rng`` a draw of its Gaussian."""

    def choose(env: MapExploreEnv):
        return net.act(env._obs(), rng)

    return choose


def frontier_chooser():
    from planning.frontier import FrontierPolicy

    state = {"policy": None, "driver": None}

    def choose(env: MapExploreEnv):
        d = env.driver
        if state["driver"] is not d:
            state["policy"], state["driver"] = FrontierPolicy(resolution_m=d.map.spec.resolution_m), d
        p = state["policy"]
        shape = d.map.spec.shape
        if getattr(p, "_shape", shape) != shape:  # the map grew: follow its growth (top-left)
            top = int(round((p._origin[1] - d.map.spec.origin_z) / d.map.spec.resolution_m))
            left = int(round((p._origin[0] - d.map.spec.origin_x) / d.map.spec.resolution_m))
            p.shift(top, left)
        p._shape, p._origin = shape, (d.map.spec.origin_x, d.map.spec.origin_z)
        cell = d.cell()
        rc = (int(cell[0]), int(cell[1]))
        if p.goal is not None and math.hypot(p.goal[0] - cell[0], p.goal[1] - cell[1]) * d.map.spec.resolution_m < 0.5:
            p.forget_goal(failed=True)
        g = p(d.map.obstacle, d.map.explored, rc)
        return _action_of(env, rc, g)

    return choose


def random_chooser(seed: int):
    rng = np.random.default_rng(seed)

    def choose(env: MapExploreEnv):
        return rng.uniform(-1.0, 1.0, 2)

    return choose


def _action_of(env: MapExploreEnv, rc, goal) -> np.ndarray:
    """The action whose goal is cell ``goal`` (None: stay)."""
    if goal is None:
        return np.zeros(2)
    n = env.config.goal_range_m / env.driver.map.spec.resolution_m
    return np.clip(np.array([(goal[0] - rc[0]) / n, (goal[1] - rc[1]) / n]), -1.0, 1.0)


def evaluate(net, episodes: list[tuple[str, int]], ecfg: ExploreEnvConfig) -> dict:
    """Mean explored m^2 and coverage of the held-out episodes, and ``action_spread``: the standard deviation of
    the network's mean actions over all their decisions (the mean of the two axes). Near 0 the actor has
    collapsed to one goal offset whatever the map (``PolicyTrainConfig.share_extractor``)."""
    env = MapExploreEnv(ecfg)
    actions: list[np.ndarray] = []
    choose = learned_chooser(net)

    def logged(e):
        a = choose(e)
        actions.append(a)
        return a

    rows = [rollout(env, logged, s, seed) for s, seed in episodes]
    keys = [k for k in rows[0] if k.startswith(("explored", "coverage"))]
    out = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    out["action_spread"] = action_spread(actions)
    return out


def action_spread(actions) -> float:
    """Mean over the two action axes of the standard deviation of ``actions`` (N, 2)."""
    a = np.asarray(actions, float).reshape(-1, 2)
    return float(a.std(axis=0).mean()) if len(a) > 1 else 0.0


# ------------------------------------------------------------------------------------------ train
def curve_png(run: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    log = _csv(run / "log.csv")
    if log:
        x = [float(r["env_steps"]) for r in log]
        y = [float(r["train_coverage"]) for r in log]
        k = max(1, len(y) // 20)
        ys = np.convolve(y, np.ones(k) / k, mode="valid")
        ax.plot(x[k - 1 :], ys, color="0.6", label="training episodes (running mean)")
    ev = _csv(run / "eval.csv")
    if ev:
        ax.plot(
            [float(r["env_steps"]) for r in ev],
            [float(r["coverage_500"]) for r in ev],
            "o-",
            label="held-out val, 500 steps",
        )
    ax.set_xlabel("environment steps (low-level)")
    ax.set_ylabel("coverage (explored free floor)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    tmp = run / "curve.png.tmp"
    fig.savefig(tmp, format="png")
    plt.close(fig)
    tmp.replace(run / "curve.png")


def _csv(path: Path) -> list[dict]:
    import csv

    if not path.is_file():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def _append(path: Path, row: dict) -> None:
    """Append ``row`` to a CSV file, flushed; a column the file lacks (a run begun by an older version) gets
    the file rewritten once with it, the old rows empty there."""
    from ..base.rundir import atomic_write_text

    if path.is_file():
        with path.open() as f:
            header = f.readline().strip().split(",")
        if header != list(row):
            rows = _csv(path)
            cols = header + [k for k in row if k not in header]
            text = ",".join(cols) + "\n" + "".join(",".join(str(r.get(k) or "") for k in cols) + "\n" for r in rows)
            atomic_write_text(path, text)
            header = cols
        line = ",".join(str(row.get(k, "")) for k in header)
    else:
        path.write_text(",".join(row) + "\n")
        line = ",".join(str(v) for v in row.values())
    with path.open("a") as f:
        f.write(line + "\n")
        f.flush()


def train(
    cfg: PolicyTrainConfig, out: Path, resume: bool = False, show_progress: bool = True, command: str | None = None
) -> dict:
    from ..base.rundir import RunLock, atomic_write_text, dumps

    cfg = cfg.check()
    out = Path(out)
    conf = out / "config.json"
    if conf.is_file() and not resume:
        raise UserError(f"'{out}' already holds a run; pass --resume to continue it or choose another --out")
    if resume and not conf.is_file():
        raise UserError(f"'{out}' holds no run to resume (no config.json)")
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):
        if resume:
            saved = json.loads(conf.read_text())
            mine = asdict(cfg)
            defaults = {**asdict(PolicyTrainConfig()), **LEGACY}  # a setting added since the run was written
            diff = sorted(
                k for k in set(saved) | set(mine) if k != "updates" and saved.get(k, defaults.get(k)) != mine.get(k)
            )
            if diff:
                raise UserError(
                    f"--resume with other settings than the run's ({', '.join(diff)}); only --updates may change"
                )
            atomic_write_text(conf, dumps(mine, indent=1) + "\n")
        else:
            atomic_write_text(conf, dumps(asdict(cfg), indent=1) + "\n")
        if command:
            with (out / "commands.txt").open("a") as f:
                f.write(command + "\n")
        return _train(cfg, out, resume, show_progress)


def _train(cfg: PolicyTrainConfig, out: Path, resume: bool, show_progress: bool) -> dict:
    from tqdm import tqdm

    from mapping.checkpoints import save_model

    model, wrappers = build(cfg)
    state = out / "state.safetensors"
    start = 0
    if cfg.init and not (resume and state.is_file()):
        load_actor(model, cfg.init)
    if resume and state.is_file():
        start = load_state(state, model, wrappers)["update"]
        for p in ("log.csv", "eval.csv"):  # rows written after the state are redone
            rows = [r for r in _csv(out / p) if int(r["update"]) <= start]
            if (out / p).is_file():
                (out / p).unlink()
            for r in rows:
                _append(out / p, r)
    ecfg = env_config(cfg)
    ncfg = net_config(ecfg, cfg.feature_norm)
    held = eval_episodes(cfg.eval_scenes, cfg.eval_starts)
    per_update = cfg.n_envs * (cfg.episode_steps // ecfg.steps_per_goal)
    bar = tqdm(total=cfg.updates, initial=start, desc="train policy", unit="update", disable=not show_progress)
    t_run = time.perf_counter()
    for u in range(start + 1, cfg.updates + 1):
        t0 = time.perf_counter()
        model.learn(total_timesteps=per_update, reset_num_timesteps=False)
        dt = time.perf_counter() - t0
        done = [i for w in wrappers for i in w.finished]
        for w in wrappers:
            w.finished.clear()
        row = {
            "update": u,
            "env_steps": u * per_update * ecfg.steps_per_goal,
            "train_coverage": round(float(np.mean([d["coverage"] for d in done])) if done else float("nan"), 4),
            "train_explored_m2": round(float(np.mean([d["explored_m2"] for d in done])) if done else float("nan"), 3),
            "env_steps_per_s": round(per_update * ecfg.steps_per_goal / dt, 1),
            "decisions_per_s": round(per_update / dt, 2),
            "updates_per_s": round(1.0 / dt, 4),
        }
        _append(out / "log.csv", row)
        if cfg.eval_every and u % cfg.eval_every == 0:
            ev = evaluate(deployed(model, ncfg), held, replace(ecfg, max_steps=500))
            _append(
                out / "eval.csv",
                {"update": u, "env_steps": row["env_steps"], **{k: round(v, 4) for k, v in ev.items()}},
            )
            bar.set_postfix(cov=f"{ev.get('coverage_500', float('nan')):.3f}")
        if u % cfg.ckpt_every == 0 or u == cfg.updates:
            save_state(out / "state.safetensors", model, wrappers, u, {})
            curve_png(out)
        bar.update(1)
    bar.close()
    net = deployed(model, ncfg)
    meta = {"train": asdict(cfg), "updates": cfg.updates, "seconds_this_session": round(time.perf_counter() - t_run, 1)}
    save_model(net, "global-policy", out / "model.safetensors", meta)
    curve_png(out)
    return {"out": str(out), "updates": cfg.updates, **(_csv(out / "eval.csv") or [{}])[-1]}


# ------------------------------------------------------------------------------ eval exploration
POLICIES = ("learned", "learned-sampled", "frontier", "random")


def scene_episodes(scenes: list[str], starts: int, seed: int) -> list[tuple[str, int]]:
    """(scene, seed) pairs: ``starts`` seeded starts per scene."""
    return [(s, derive(seed, i, j)) for i, s in enumerate(scenes) for j in range(starts)]


def chooser(name: str, checkpoint: str | None, seed: int):
    if name in ("learned", "learned-sampled"):
        from ..agent.components import load_global_policy

        rng = np.random.default_rng(seed) if name == "learned-sampled" else None
        return learned_chooser(load_global_policy(checkpoint), rng)
    if name == "frontier":
        return frontier_chooser()
    if name == "random":
        return random_chooser(seed)
    raise UserError(f"unknown policy '{name}'; choose from {', '.join(POLICIES)}")


def explore_eval(
    scenes: list[str],
    policies: list[str],
    starts: int = 2,
    seed: int = 0,
    max_steps: int = 1000,
    checkpoint: str | None = None,
    out: Path | None = None,
    show_progress: bool = True,
    up: str = "y",
    scale: float = 1.0,
) -> dict:
    """Exploration-only episodes in the map-level environment: every policy on the same (scene, start)
    pairs; explored m^2 and coverage at 250 / 500 / 1,000 steps (means, and 95% bootstrap intervals of the
    mean coverage). Per-episode rows are appended to ``out/episodes.jsonl``; ``out/summary.json`` and
    ``out/coverage.png`` are written at the end."""
    from tqdm import tqdm

    from ..base.rundir import atomic_write_text, dumps

    eps = scene_episodes(scenes, starts, seed)
    if max_steps % 25:
        raise UserError(f"--max-steps {max_steps} is not a multiple of 25 (the decision period)")
    env = MapExploreEnv(ExploreEnvConfig(max_steps=max_steps, episodes_per_scene=10**9, up=up, scale=scale))
    rows: list[dict] = []
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    f = (out / "episodes.jsonl").open("w") if out is not None else None
    try:
        bar = tqdm(total=len(eps) * len(policies), desc="eval exploration", disable=not show_progress)
        for name in policies:
            for k, (scene, s) in enumerate(eps):
                row = {"policy": name, **rollout(env, chooser(name, checkpoint, derive(seed, k, 99)), scene, s)}
                rows.append(row)
                if f is not None:
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                bar.update(1)
        bar.close()
    finally:
        if f is not None:
            f.close()
    summary: dict = {"scenes": scenes, "starts": starts, "seed": seed, "episodes": len(eps), "policies": {}}
    rng = np.random.default_rng(0)
    for name in policies:
        mine = [r for r in rows if r["policy"] == name]
        d: dict = {}
        for k in mine[0]:
            if k.startswith(("explored_m2_", "coverage_")):
                v = np.array([r[k] for r in mine], float)
                d[k] = round(float(v.mean()), 4)
                if k.startswith("coverage_") and len(v) > 1:
                    boots = v[rng.integers(0, len(v), (2000, len(v)))].mean(1)
                    d[k + "_ci95"] = [
                        round(float(np.quantile(boots, 0.025)), 4),
                        round(float(np.quantile(boots, 0.975)), 4),
                    ]
        summary["policies"][name] = d
    if out is not None:
        atomic_write_text(out / "summary.json", dumps(summary, indent=1) + "\n")
        _coverage_png(summary, out / "coverage.png")
    return summary


def _coverage_png(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.5), dpi=110)
    for name, d in summary["policies"].items():
        marks = sorted(int(k.split("_")[1]) for k in d if k.startswith("coverage_") and not k.endswith("ci95"))
        ys = [d[f"coverage_{m}"] for m in marks]
        lo = [d.get(f"coverage_{m}_ci95", [y, y])[0] for m, y in zip(marks, ys)]
        hi = [d.get(f"coverage_{m}_ci95", [y, y])[1] for m, y in zip(marks, ys)]
        ax.plot(marks, ys, "o-", label=name)
        ax.fill_between(marks, lo, hi, alpha=0.15)
    ax.set_xlabel("steps")
    ax.set_ylabel("coverage (explored free floor)")
    ax.set_title(f"{summary['episodes']} episodes on {len(summary['scenes'])} scenes", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    tmp.replace(path)


# ------------------------------------------------------------------------ against the simulator
def coverage_check(
    scenes: list[str], seed: int = 0, steps: int = 500, up: str = "y", scale: float = 1.0, show_progress: bool = False
) -> list[dict]:
    """The map-level environment against the full simulator: per scene, an episode of the frontier policy in
    the map-level environment records its long-term goals (episode-frame metres); the same start, noise seed
    and goals (each at the same decision) are replayed by the same driver whose patches are the depth
    projection of rendered frames (``mapping.projection.project_depth`` of ``sim.render``). Explored m^2 of
    the true map at ``steps`` from both, and their difference."""
    from tqdm import tqdm

    from mapping.projection import MapperConfig, project_depth

    from ..sim.camera import CameraConfig
    from ..sim.explore_env import Driver
    from ..sim.render import Renderer
    from ..sim.scenes import load_scene

    ecfg = ExploreEnvConfig(max_steps=steps, episodes_per_scene=10**9, up=up, scale=scale)
    cam, proj = CameraConfig(), MapperConfig()
    out = []
    for i, spec in enumerate(tqdm(scenes, desc="coverage check", disable=not show_progress)):
        s = derive(seed, i)
        env = MapExploreEnv(ecfg)
        env.reset(seed=s, options={"scene": spec})
        grid = env._grid
        choose = frontier_chooser()
        goals = []
        t0 = time.perf_counter()
        done = False
        while not done:
            a = choose(env)
            r, c = env.goal_of(a)
            goals.append(env.driver.map.spec.cell_to_world(r, c))
            _, _, term, trunc, info = env.step(a)
            done = term or trunc
        t_map = time.perf_counter() - t0
        map_m2 = info["explored_m2"]
        # the same episode with rendered depth
        renderer = Renderer(load_scene(spec, up=up, scale=scale))

        def sense(pose, renderer=renderer):
            return project_depth(renderer.render(pose, cam).depth, cam.hfov_deg, cam.height_m, proj)

        env.reset(seed=s, options={"scene": spec})  # the same start, its generator where the first episode's was
        start, rng = env.driver.start, env.np_random
        t0 = time.perf_counter()
        d = Driver(grid, start, ecfg, rng, sense)
        for gx, gz in goals:
            d.drive(d.map.spec.world_to_cell(gx, gz), ecfg.steps_per_goal)
        t_sim = time.perf_counter() - t0
        out.append(
            {
                "scene": spec,
                "map_level_m2": round(map_m2, 2),
                "simulator_m2": round(d.explored_m2(), 2),
                "difference_m2": round(map_m2 - d.explored_m2(), 2),
                "map_level_coverage": round(info["coverage"], 4),
                "simulator_coverage": round(d.coverage(), 4),
                "map_level_s": round(t_map, 2),
                "simulator_s": round(t_sim, 2),
            }
        )
    return out


def bench_env(scene: str = "procedural:v1/5", decisions: int = 40, seed: int = 0) -> dict:
    """Decisions (global steps) and low-level steps per second of the map-level environment under the random
    policy, on one thread, with the scene already loaded; and one PPO update's time at the training defaults
    is in ``log.csv`` of a run (``updates_per_s``)."""
    import torch

    torch.set_num_threads(1)
    env = MapExploreEnv(ExploreEnvConfig(max_steps=decisions * 25, episodes_per_scene=10**9))
    env.reset(seed=seed, options={"scene": scene})
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(decisions):
        env.step(rng.uniform(-1, 1, 2))
    dt = time.perf_counter() - t0
    return {
        "scene": scene,
        "decisions": decisions,
        "global_steps_per_s": round(decisions / dt, 2),
        "env_steps_per_s": round(decisions * 25 / dt, 1),
    }


def is_policy_run(doc: dict) -> bool:
    """Whether a run's config.json is a ``train policy`` run's."""
    return isinstance(doc, dict) and {"episode_steps", "n_envs", "updates"} <= set(doc)


def export(run: Path, out: Path) -> dict:
    """The deployed actor of a policy run's last train state (finished or not) as a checkpoint with its card
    data: the commands, updates, environment steps, training seconds, hardware, the last held-out row."""
    import platform

    from mapping.checkpoints import save_model

    run, out = Path(run), Path(out)
    if not (run / "state.safetensors").is_file():
        raise UserError(f"'{run}' has no train state yet (state.safetensors is written every --ckpt-every updates)")
    cfg = PolicyTrainConfig(**{**LEGACY, **json.loads((run / "config.json").read_text())}).check()
    model, wrappers = build(cfg)
    meta = load_state(run / "state.safetensors", model, wrappers)
    u = int(meta["update"])
    ecfg = env_config(cfg)
    net = deployed(model, net_config(ecfg, cfg.feature_norm))
    log = [r for r in _csv(run / "log.csv") if int(r["update"]) <= u]
    ev = [r for r in _csv(run / "eval.csv") if int(r["update"]) <= u]
    card = {
        "train": asdict(cfg),
        "commands": (run / "commands.txt").read_text().splitlines() if (run / "commands.txt").is_file() else [],
        "updates": u,
        "env_steps": u * cfg.n_envs * cfg.episode_steps,
        "decisions": u * cfg.n_envs * (cfg.episode_steps // ecfg.steps_per_goal),
        "train_seconds": round(sum(1.0 / float(r["updates_per_s"]) for r in log), 1),
        "hardware": f"{platform.processor() or platform.machine()}, {cfg.threads} thread(s)",
        "held_out_last": ev[-1] if ev else None,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    save_model(net, "global-policy", out, card)
    return {"out": str(out), "updates": u, "env_steps": card["env_steps"], "train_seconds": card["train_seconds"]}
