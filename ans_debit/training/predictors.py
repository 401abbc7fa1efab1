"""Goal-detector predictors scored by ``ans-debit eval rpev`` on a fixed pair set.

``constant``  the train pairs' mean t and mean v, R = identity (what a detector that learnt nothing
              from the images would say);
``oracle``    the labels themselves (the metrics' ceiling; a check of the evaluation);
``matching``  the feature-matching detector (``perception.matching``), its v mapping calibrated on the
              train pairs; it sees the observation's depth;
``debit``     a trained checkpoint (``--checkpoint``).

Train statistics come from a train pair set drawn from training apartments (``train_pairs``: 6 scenes,
seed 0, cached with the view pools), never from the evaluation pairs.
"""

from __future__ import annotations

import numpy as np

from .pairs import PairSet, PoolConfig, build_pools, pairs_from_pools

SEES_DEPTH = {"constant": False, "oracle": True, "matching": True, "debit": False}


def train_pairs(n: int = 300, scenes: int = 6, seed: int = 0, progress=None) -> PairSet:
    """A fixed train pair set (``scenes`` training apartments drawn with ``seed``)."""
    from ..sim.scenes import TRAIN_SEED_RANGE

    rng = np.random.default_rng(np.random.SeedSequence([0x7A2, seed]))
    ids = [f"procedural:v1/{int(s)}" for s in rng.choice(TRAIN_SEED_RANGE[1], scenes, replace=False)]
    pools = build_pools(ids, PoolConfig(goals=6), seed, progress=progress)
    ps, _ = pairs_from_pools(pools, min(n, sum(int((p.part >= 0).sum()) for p in pools.values())), seed)
    return ps


def predict_constant(ps: PairSet, train: PairSet) -> dict:
    P = len(ps.v)
    return {
        "t": np.repeat(train.t.mean(0, keepdims=True), P, 0),
        "R": np.repeat(np.eye(3)[None], P, 0),
        "v": np.full(P, float(train.v.mean())),
    }


def predict_oracle(ps: PairSet) -> dict:
    return {"t": ps.t.astype(float), "R": ps.R.astype(float), "v": ps.v.astype(float)}


def matching_outputs(ps: PairSet, config=None, hfov_deg: float = 90.0, progress=None):
    from perception.matching import FeatureMatcher, MatchingConfig

    m = FeatureMatcher(config or MatchingConfig(), hfov_deg)
    t, R, v, frac = [], [], [], []
    for i in range(len(ps.v)):
        m.set_goal(ps.goal[i], float(ps.goal_hfov[i]))
        r = m(ps.obs[i], ps.obs_depth[i].astype(np.float32))
        t.append(r.t), R.append(r.R), v.append(r.v), frac.append(r.patch_fraction)
        if progress:
            progress(1)
    return np.array(t), np.array(R), np.array(v), np.array(frac)


def calibrated_matching_config(train: PairSet, config=None):
    """The matching config with (v_scale, v_offset) fitted on ``train``."""
    from dataclasses import replace

    from perception.matching import MatchingConfig, calibrate

    cfg = config or MatchingConfig()
    _, _, _, frac = matching_outputs(train, cfg)
    a, b = calibrate(frac, train.v)
    return replace(cfg, v_scale=a, v_offset=b)


def predict_matching(ps: PairSet, config, progress=None) -> dict:
    t, R, v, _ = matching_outputs(ps, config, progress=progress)
    return {"t": t, "R": R, "v": v}


def predict_checkpoint(ps: PairSet, path, batch: int = 32, progress=None) -> dict:
    import torch

    from perception.checkpoints import load
    from perception.model import Binocular

    model = load(path).eval()
    out = {"t": [], "R": [], "v": []}
    with torch.no_grad():
        for s in range(0, len(ps.v), batch):
            obs = Binocular.preprocess(torch.from_numpy(ps.obs[s : s + batch]))
            goal = Binocular.preprocess(torch.from_numpy(ps.goal[s : s + batch]))
            r = model.rpev(obs, goal)
            out["t"].append(r.t.numpy()), out["R"].append(r.R.numpy()), out["v"].append(r.v.numpy())
            if progress:
                progress(len(obs))
    return {k: np.concatenate(v).astype(float) for k, v in out.items()}
