#!/usr/bin/env python
"""The agent's map beside the true one: one val episode run under one or more configurations (a row each),
snapshots at chosen steps, the agent's own map on the left of each pair and the scene's truth on the same
grid on the right.

    python scripts/map_beside_truth.py --out FIG.png [--episode 0] [--steps 49,199,399] \
        --arm "LABEL" [--set KEY=VALUE ...] [--arm "LABEL2" --set ...]

Each ``--arm`` starts a configuration; the ``--set`` options after it are its overrides of the run config
(the same keys as ``ans-debit run --set``; ``agent.mapper``, ``agent.pose`` ... included). The episode is
entry ``--episode`` of the split's stratified order (as ``ans-debit run --episodes N`` takes them), with the
runner's seed for that index, so a panel shows what that run did. The truth panel is the evaluator's: the
scene's obstacles (``ans_debit.sim.privileged``), what the agent truly saw (the depth projection at the true pose,
lighter), the true path (red) and the path the agent believes it took (blue); nothing of it reaches the agent.
Writes FIG.png and FIG.json (per arm and step: map obstacle IoU as the runner scores it, explored areas).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

UNKNOWN, FREE, OBST, VISITED = (0.62, 0.62, 0.62), (1.0, 1.0, 1.0), (0.12, 0.12, 0.12), (0.55, 0.7, 1.0)


def parse_arms(argv: list[str]) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """Split the command line at each ``--arm LABEL``: (the common options, [(label, its --set values)])."""
    common, arms = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--arm":
            if i + 1 >= len(argv):
                raise SystemExit("map_beside_truth: --arm needs a label")
            arms.append((argv[i + 1], []))
            i += 2
        elif a == "--set" and arms:
            if i + 1 >= len(argv):
                raise SystemExit("map_beside_truth: --set needs KEY=VALUE")
            arms[-1][1].append(argv[i + 1])
            i += 2
        else:
            common.append(a)
            i += 1
    if not arms:
        raise SystemExit("map_beside_truth: give at least one --arm LABEL [--set KEY=VALUE ...]")
    return common, arms


def run_arm(sets: list[str], split: str, index: int, steps: list[int]) -> list[dict]:
    from ans_debit.agent.components import is_oracle_config
    from ans_debit.base.configtools import apply_override
    from ans_debit.runs import runner
    from ans_debit.runs.config import RunConfig, check
    from ans_debit.runs.evaluation import Tracker
    from ans_debit.sim.privileged import EnvPrivileged

    cfg = RunConfig()
    for s in [f"episodes.split={split}", f"episodes.num_episodes={index + 1}", *sets]:
        cfg = apply_override(cfg, s)
    cfg, episodes = runner.resolve(check(cfg))
    ep = episodes[index]
    agent = runner.make_agent(cfg)
    env = runner._env_for(cfg, True)
    seed = runner.episode_seed(cfg.seed, index)
    obs, info = env.reset(seed=seed, options={"episode": ep})
    agent.reset(seed, EnvPrivileged(env) if is_oracle_config(cfg.agent) else None)
    track = Tracker(cfg)
    true_path, believed, shots = [], [], []
    for step in range(max(steps) + 1):
        track.before_act(env, obs)
        a = agent.act({k: obs[k] for k in agent.sensors})
        track.after_act(agent, step)
        true_path.append((track.truth.x, track.truth.z))
        believed.append((agent.last_pose.x, agent.last_pose.z))
        if step in steps:
            gmap = agent.map
            rec = track.record(env, agent)
            shots.append(
                {
                    "step": step,
                    "spec": gmap.spec,
                    "data": gmap.data.copy(),
                    "truth": EnvPrivileged(env).obstacle_map(gmap.spec),
                    "seen": track.seen_on(gmap.spec),
                    "true_path": list(true_path),
                    "believed": list(believed),
                    "map_obstacle_iou": rec["map_obstacle_iou"],
                    "explored_area_m2": rec["explored_area_m2"],
                    "true_explored_area_m2": rec["true_explored_area_m2"],
                }
            )
        obs, _, terminated, _, info = env.step(a)
        if terminated:
            break
    return [dict(s, episode_id=ep.episode_id, ended_at=step) for s in shots]


def _rgb_agent(data: np.ndarray) -> np.ndarray:
    img = np.empty(data.shape[1:] + (3,))
    img[:] = UNKNOWN
    img[data[1] > 0.5] = FREE
    img[data[3] > 0.5] = VISITED
    img[data[0] > 0.5] = OBST
    return img


def _rgb_truth(truth: np.ndarray, seen: np.ndarray) -> np.ndarray:
    img = np.empty(truth.shape + (3,))
    img[:] = UNKNOWN
    img[truth < 0.5] = (0.85, 0.85, 0.85)
    img[(truth < 0.5) & seen] = FREE
    img[truth > 0.5] = (0.45, 0.45, 0.45)
    img[(truth > 0.5) & seen] = OBST
    return img


def main(argv=None) -> int:
    common, arms = parse_arms(list(sys.argv[1:] if argv is None else argv))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--split", default="val")
    ap.add_argument("--steps", default="49,199,399")
    ap.add_argument("--title", default=None)
    args = ap.parse_args(common)
    steps = sorted(int(s) for s in args.steps.split(","))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [(label, run_arm(sets, args.split, args.episode, steps)) for label, sets in arms]
    ncol = 2 * len(steps)
    fig, axes = plt.subplots(len(arms), ncol, figsize=(2.6 * ncol, 2.9 * len(arms)), squeeze=False)
    summary = {"split": args.split, "episode": args.episode, "arms": []}
    for row, (label, shots) in enumerate(results):
        summary["arms"].append(
            {
                "label": label,
                "sets": arms[row][1],
                "episode_id": shots[0]["episode_id"] if shots else None,
                "shots": [
                    {k: s[k] for k in ("step", "map_obstacle_iou", "explored_area_m2", "true_explored_area_m2")}
                    for s in shots
                ],
            }
        )
        for k in range(len(steps)):
            ax_a, ax_t = axes[row][2 * k], axes[row][2 * k + 1]
            for ax in (ax_a, ax_t):
                ax.set_xticks([])
                ax.set_yticks([])
            if k >= len(shots):
                ax_a.set_title(f"{label}: ended before step {steps[k]}", fontsize=7)
                continue
            s = shots[k]
            known = (s["data"][1] > 0.5) | s["seen"]
            rr, cc = np.nonzero(known)
            pad = 10
            r0, r1 = max(rr.min() - pad, 0), min(rr.max() + pad, known.shape[0])
            c0, c1 = max(cc.min() - pad, 0), min(cc.max() + pad, known.shape[1])
            spec = s["spec"]
            ax_a.imshow(_rgb_agent(s["data"])[r0:r1, c0:c1], interpolation="nearest")
            ax_t.imshow(_rgb_truth(s["truth"], s["seen"])[r0:r1, c0:c1], interpolation="nearest")
            for ax, path, colour in (
                (ax_t, s["true_path"], "red"),
                (ax_t, s["believed"], "blue"),
                (ax_a, s["believed"], "blue"),
            ):
                p = np.asarray(path)
                r, c = spec.world_to_cell(p[:, 0], p[:, 1])
                ax.plot(np.asarray(c) - c0, np.asarray(r) - r0, color=colour, lw=0.8)
            iou = s["map_obstacle_iou"]
            ax_a.set_title(f"{label}\nstep {s['step']}: agent's map (obstacle IoU {iou:.2f})", fontsize=7)
            ax_t.set_title(f"step {s['step']}: truth", fontsize=7)
    fig.suptitle(args.title or f"{args.split} episode {args.episode} ({results[0][1][0]['episode_id']})", fontsize=9)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
