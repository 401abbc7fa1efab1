"""Running agents over episode sets: run directories, resume, worker processes, sweeps.

A run directory holds ``config.json`` (a ``RunConfig``: everything that decides the results),
``episodes.jsonl`` (one line per finished episode, appended and flushed; episodes run scene by scene),
``summary.json`` and ``summary.md`` (written atomically, also on Ctrl-C with what is done so far).
``--resume`` reads ``episodes.jsonl`` (a torn last line is dropped), checks that ``config.json`` matches,
and runs only the missing episodes; the summary is computed over all episodes in episode order, so a
resumed run ends with the same summary as an uninterrupted one. Every episode's randomness comes from
(seed, episode index) alone, so ``--workers N`` gives the same lines as one process.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .metrics import episode_metrics, summarize
from .sim.episodes import Episode, EpisodeFileError, read_episodes

FALSE_SWITCH_VISIBILITY = 0.02
"""A switch is false when the true visibility v* at the switch step is below this (less than one of
DEBiT's 49 patches visible): the goal was not actually in view."""


class UserError(Exception):
    """A mistake in the command line or its inputs: printed as one line, exit status 2."""


@dataclass
class RunConfig:
    """Everything that decides a run's results (``config.json``)."""

    agent: str = "ans"
    """ans (the navigator) or shortest-path (the privileged oracle)."""
    task: str = "imagenav"
    split: str | None = "val"
    episodes_file: str | None = None
    num_episodes: int | None = None
    seed: int = 0
    max_steps: int = 1000
    odometry_noise: float = 1.0
    scenes_dir: str | None = None
    up: str = "y"
    threshold: float = 0.5
    mapper: str = "depth"
    pose: str = "odometry"
    perception: str = "oracle"
    perception_noise: float = 0.0

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def interleave_by_scene(episodes: list[Episode]) -> list[Episode]:
    """Round-robin over scenes (file order within a scene), so a prefix covers many scenes."""
    by: dict[str, list[Episode]] = {}
    for e in episodes:
        by.setdefault(e.scene_id, []).append(e)
    out, k = [], 0
    while len(out) < len(episodes):
        for lst in by.values():
            if k < len(lst):
                out.append(lst[k])
        k += 1
    return out


def train_episodes(n: int, seed: int, task: str = "imagenav", per_scene: int = 10) -> list[Episode]:
    """``n`` episodes drawn on the fly in training apartments (seeded: scene seeds and episodes)."""
    from .sim.episodes import generate_episodes, generate_instance_episodes
    from .sim.render import Renderer
    from .sim.scenes import TRAIN_SEED_RANGE, load_scene

    rng = np.random.default_rng(np.random.SeedSequence([0x7A1, int(seed)]))
    gen = generate_instance_episodes if task == "instance_imagenav" else generate_episodes
    out: list[Episode] = []
    while len(out) < n:
        s = int(rng.integers(*TRAIN_SEED_RANGE))
        scene = load_scene(f"procedural:v1/{s}")
        k = min(per_scene, n - len(out))
        out += gen(scene, k, int(rng.integers(2**31)), renderer=Renderer(scene), id_prefix=f"train-{s}-")
    return out


def select_episodes(cfg: RunConfig) -> list[Episode]:
    from .envs import shipped_episodes

    if cfg.num_episodes is not None and cfg.num_episodes < 1:
        raise UserError(f"--episodes must be at least 1, not {cfg.num_episodes}")
    if cfg.episodes_file:
        try:
            eps = read_episodes(cfg.episodes_file)
        except EpisodeFileError as e:
            raise UserError(str(e)) from None
    elif cfg.split == "train":
        return train_episodes(cfg.num_episodes or 100, cfg.seed, cfg.task)
    else:
        try:
            eps = shipped_episodes(cfg.split, cfg.task)
        except ValueError as e:
            raise UserError(str(e)) from None
    eps = interleave_by_scene(eps)
    return eps[: cfg.num_episodes] if cfg.num_episodes is not None else eps


def validate(cfg: RunConfig) -> None:
    from .agent import MAPPERS, PERCEPTIONS, POSES

    if cfg.agent not in ("ans", "shortest-path"):
        raise UserError(f"unknown agent '{cfg.agent}'; choose ans or shortest-path")
    if not (0.0 <= cfg.threshold <= 1.0) or math.isnan(cfg.threshold):
        raise UserError(f"--threshold {cfg.threshold} is outside [0, 1]; the visibility threshold T is a fraction")
    for name, val, ok in (
        ("mapper", cfg.mapper, MAPPERS),
        ("pose", cfg.pose, POSES),
        ("perception", cfg.perception, PERCEPTIONS),
    ):
        if val not in ok:
            raise UserError(f"unknown --{name} '{val}'; choose one of {', '.join(ok)}")
    if cfg.split not in (None, "val", "test", "train"):
        raise UserError(f"unknown split '{cfg.split}'; choose val, test or train, or give --episodes-file")
    if cfg.max_steps < 1:
        raise UserError(f"--max-steps must be at least 1, not {cfg.max_steps}")


# ------------------------------------------------------------------------------ one episode
_ENV_CACHE: dict = {}


def _env_for(cfg: RunConfig):
    from .envs import ImageNavEnv, InstanceImageNavEnv
    from .sim.motion import OdometryConfig

    key = (cfg.task, cfg.scenes_dir, cfg.up, cfg.odometry_noise, cfg.agent)
    if key not in _ENV_CACHE:
        _ENV_CACHE.clear()
        cls = InstanceImageNavEnv if cfg.task == "instance_imagenav" else ImageNavEnv
        ans = cfg.agent == "ans"
        _ENV_CACHE[key] = cls(
            episodes=[],
            split=None,
            scenes_dir=cfg.scenes_dir,
            up=cfg.up,
            odometry=OdometryConfig(noise_level=cfg.odometry_noise),
            info_depth=ans,
            info_labels=ans,
        )
    return _ENV_CACHE[key]


def episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def run_one(cfg: RunConfig, index: int, ep: Episode, recorder=None) -> dict:
    """Run episode ``index`` and return its record (the line written to episodes.jsonl)."""
    from .agent import AgentConfig, ANSAgent, SwitchConfig
    from .oracle import ShortestPathAgent

    env = _env_for(cfg)
    s = episode_seed(cfg.seed, index)
    obs, info = env.reset(seed=s, options={"episode": ep})
    if cfg.agent == "ans":
        agent = ANSAgent(
            AgentConfig(
                mapper=cfg.mapper,
                pose=cfg.pose,
                perception=cfg.perception,
                perception_noise=cfg.perception_noise,
                switch=SwitchConfig(threshold=cfg.threshold),
            )
        )
        agent.reset(env, s)
        act = lambda o, i: agent.act(o, i)  # noqa: E731
    else:
        agent = ShortestPathAgent()
        agent.reset()
        act = lambda o, i: agent.act(env)  # noqa: E731
    if recorder is not None:
        recorder.begin_episode(index, env, agent, cfg)
    d0 = info["geodesic_distance"]
    stopped, steps = False, 0
    switch_vis = None
    while steps < cfg.max_steps:
        a = act(obs, info)
        if cfg.agent == "ans" and agent.switch_step is not None and switch_vis is None:
            switch_vis = float(info["visibility"])
        if recorder is not None:
            recorder.log_step(steps, obs, info, agent, a)
        obs, reward, terminated, truncated, info = env.step(a)
        steps += 1
        if terminated:
            stopped = True
            break
    m = episode_metrics(stopped, d0, info["geodesic_distance"], info["path_length"], steps)
    rec = {
        "index": index,
        "episode_id": ep.episode_id,
        "scene_id": ep.scene_id,
        "difficulty": ep.difficulty,
        "geodesic_distance": ep.geodesic_distance,
        "called_stop": stopped,
        **m._asdict(),
        "switch_step": getattr(agent, "switch_step", None),
        "switch_true_visibility": switch_vis,
        "false_switch": None if switch_vis is None else bool(switch_vis < FALSE_SWITCH_VISIBILITY),
        "final_mode": getattr(agent, "mode", None),
    }
    if recorder is not None:
        recorder.end_episode(rec)
    return rec


_WORKER_CFG: RunConfig | None = None


def _worker_init(cfg_dict: dict) -> None:
    global _WORKER_CFG
    _WORKER_CFG = RunConfig.from_dict(cfg_dict)


def _worker_run(job):
    index, ep_dict = job
    return run_one(_WORKER_CFG, index, Episode.from_habitat(ep_dict))


# ---------------------------------------------------------------------------------- a run
def read_records(path: Path) -> list[dict]:
    """Finished episodes of a run (a torn last line, from a killed run, is dropped)."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return out


def summarize_run(records: list[dict], cfg: RunConfig) -> dict:
    records = sorted(records, key=lambda r: r["index"])
    s = summarize(records)
    switched = [r for r in records if r.get("switch_step") is not None]
    s["switched_fraction"] = len(switched) / len(records) if records else float("nan")
    s["mean_switch_step"] = float(np.mean([r["switch_step"] for r in switched])) if switched else float("nan")
    fs = [r["false_switch"] for r in switched if r.get("false_switch") is not None]
    s["false_switch_rate"] = float(np.mean(fs)) if fs else float("nan")
    s["config"] = asdict(cfg)
    return s


def write_summary(out_dir: Path, records: list[dict], cfg: RunConfig) -> dict:
    summary = summarize_run(records, cfg)
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out_dir / "summary.md", summary_markdown(summary))
    return summary


def run_episodes(
    cfg: RunConfig, out_dir: Path, workers: int = 1, resume: bool = False, recorder=None, show_progress: bool = True
) -> dict:
    """Run ``cfg`` into ``out_dir`` and return the summary (see the module docstring)."""
    from .sim.meshio import SceneLoadError
    from .sim.scenes import resolve_scene_path

    validate(cfg)
    if workers < 1:
        raise UserError(f"--workers must be at least 1, not {workers}")
    if recorder is not None and workers > 1:
        raise UserError("a rerun recording (--rrd/--spawn) is made by one process; use --workers 1 with it")
    out_dir = Path(out_dir)
    cfg_path = out_dir / "config.json"
    if out_dir.exists() and any(out_dir.iterdir()) and not resume:
        raise UserError(
            f"run directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    if resume and cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        if old != asdict(cfg):
            diff = sorted(k for k in set(old) | set(asdict(cfg)) if old.get(k) != asdict(cfg).get(k))
            raise UserError(
                f"--resume: '{cfg_path}' was made with other settings ({', '.join(diff)}); rerun with the "
                f"same options or choose another --out"
            )
    episodes = select_episodes(cfg)
    for spec in sorted({e.scene_id for e in episodes}):  # fail before anything is written
        try:
            resolve_scene_path(spec, cfg.scenes_dir)
        except SceneLoadError as e:
            raise UserError(str(e)) from None
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if not cfg_path.exists():
            atomic_write_text(cfg_path, json.dumps(asdict(cfg), indent=2) + "\n")
        probe = out_dir / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write to run directory '{out_dir}': {e.strerror}") from None
    jsonl = out_dir / "episodes.jsonl"
    records = read_records(jsonl)
    text = jsonl.read_text() if jsonl.exists() else ""
    if text and (not text.endswith("\n") or text.count("\n") != len(records)):  # drop a torn line first
        atomic_write_text(jsonl, "".join(json.dumps(r) + "\n" for r in records))
    done = {r["index"] for r in records}
    # execute scene by scene (scenes are generated once per process), in a fixed order
    first = {}
    for i, e in enumerate(episodes):
        first.setdefault(e.scene_id, i)
    todo = sorted(
        ((i, e) for i, e in enumerate(episodes) if i not in done), key=lambda ie: (first[ie[1].scene_id], ie[0])
    )
    bar = tqdm(total=len(episodes), initial=len(done), desc="episodes", unit="ep", disable=not show_progress)

    def sr():
        return sum(r["success"] for r in records) / max(len(records), 1)

    interrupted = False
    try:
        with bar, open(jsonl, "a") as f:
            if workers == 1:
                results = (run_one(cfg, i, e, recorder) for i, e in todo)
                pool = None
            else:
                pool = mp.get_context("fork").Pool(workers, initializer=_worker_init, initargs=(asdict(cfg),))
                results = pool.imap(_worker_run, [(i, e.to_habitat()) for i, e in todo], chunksize=1)
            try:
                for rec in results:
                    f.write(json.dumps(rec) + "\n")
                    f.flush()
                    records.append(rec)
                    bar.update(1)
                    bar.set_postfix(SR=f"{sr():.2f}")
            finally:
                if pool is not None:
                    pool.terminate()
                    pool.join()
    except KeyboardInterrupt:
        interrupted = True
    except SceneLoadError as e:
        raise UserError(str(e)) from None
    summary = write_summary(out_dir, records, cfg) if records else {"episodes": 0}
    if interrupted:
        raise KeyboardInterrupt
    return summary


def _fmt(s: dict, k: str) -> str:
    v, ci = s.get(k), s.get(f"{k}_ci95")
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def summary_markdown(summary: dict) -> str:
    rows = [("all", summary)] + list(summary.get("by_difficulty", {}).items())
    lines = ["| subset | episodes | SR | SPL | soft-SPL | DTG (m) |", "|---|---|---|---|---|---|"]
    for name, s in rows:
        lines.append(
            f"| {name} | {s['episodes']} | {_fmt(s, 'success_rate')} | {_fmt(s, 'spl')} | "
            f"{_fmt(s, 'soft_spl')} | {_fmt(s, 'distance_to_goal')} |"
        )
    cfg = summary.get("config", {})
    head = (
        f"# Run summary\n\nagent {cfg.get('agent')}, mapper {cfg.get('mapper')}, pose {cfg.get('pose')}, "
        f"perception {cfg.get('perception')}, T = {cfg.get('threshold')}, split {cfg.get('split')}\n\n"
        "Means with 95% intervals (Wilson for SR, bootstrap for the others).\n\n"
    )
    tail = (
        f"\nswitched in {summary.get('switched_fraction', float('nan')):.3f} of the episodes, mean switch step "
        f"{summary.get('mean_switch_step', float('nan')):.1f}, false-switch rate "
        f"{summary.get('false_switch_rate', float('nan')):.3f}\n"
    )
    return head + "\n".join(lines) + "\n" + tail


# -------------------------------------------------------------------------------------- sweeps
def parse_thresholds(spec: str) -> list[float]:
    """``lo:hi:step`` (inclusive) or a comma list; every T in [0, 1]."""
    try:
        if ":" in spec:
            lo, hi, st = (float(x) for x in spec.split(":"))
            if st <= 0:
                raise ValueError
            n = int(math.floor((hi - lo) / st + 1e-9)) + 1
            ts = [round(lo + k * st, 6) for k in range(max(n, 0))]
        else:
            ts = [float(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--thresholds '{spec}' is not lo:hi:step (e.g. 0.1:0.9:0.1) or a list (0.2,0.5,0.8)") from None
    if not ts:
        raise UserError(f"--thresholds '{spec}' gives no threshold")
    bad = [t for t in ts if not 0.0 <= t <= 1.0]
    if bad:
        raise UserError(f"thresholds {bad} are outside [0, 1]")
    return ts


SWEEP_COLUMNS = [
    "threshold",
    "episodes",
    "success_rate",
    "sr_lo",
    "sr_hi",
    "spl",
    "spl_lo",
    "spl_hi",
    "soft_spl",
    "soft_spl_lo",
    "soft_spl_hi",
    "dtg",
    "dtg_lo",
    "dtg_hi",
    "mean_switch_step",
    "false_switch_rate",
    "switched_fraction",
]


def run_sweep(
    cfg: RunConfig,
    thresholds: list[float],
    out_dir: Path,
    workers: int = 1,
    resume: bool = False,
    show_progress: bool = True,
) -> list[dict]:
    """One run per threshold under ``out_dir/T_<t>``; then sweep.csv, sweep.md and sweep.png."""
    from dataclasses import replace

    from viz.figures import sweep_plot

    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not resume:
        raise UserError(
            f"sweep directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    rows = []
    for t in thresholds:
        sub = out_dir / f"T_{t:.2f}"
        if show_progress:
            print(f"threshold {t:.2f} -> {sub}")
        s = run_episodes(
            replace(cfg, threshold=t), sub, workers=workers, resume=resume or sub.exists(), show_progress=show_progress
        )
        rows.append(
            {
                "threshold": t,
                "episodes": s["episodes"],
                "success_rate": s["success_rate"],
                "sr_lo": s["success_rate_ci95"][0],
                "sr_hi": s["success_rate_ci95"][1],
                "spl": s["spl"],
                "spl_lo": s["spl_ci95"][0],
                "spl_hi": s["spl_ci95"][1],
                "soft_spl": s["soft_spl"],
                "soft_spl_lo": s["soft_spl_ci95"][0],
                "soft_spl_hi": s["soft_spl_ci95"][1],
                "dtg": s["distance_to_goal"],
                "dtg_lo": s["distance_to_goal_ci95"][0],
                "dtg_hi": s["distance_to_goal_ci95"][1],
                "mean_switch_step": s["mean_switch_step"],
                "false_switch_rate": s["false_switch_rate"],
                "switched_fraction": s["switched_fraction"],
            }
        )
    csv = (
        ",".join(SWEEP_COLUMNS)
        + "\n"
        + "".join(
            ",".join(f"{r[c]:.6g}" if isinstance(r[c], float) else str(r[c]) for c in SWEEP_COLUMNS) + "\n"
            for r in rows
        )
    )
    atomic_write_text(out_dir / "sweep.csv", csv)
    md = [
        "# Threshold sweep",
        "",
        f"agent {cfg.agent}, mapper {cfg.mapper}, pose {cfg.pose}, perception "
        f"{cfg.perception} (noise {cfg.perception_noise}), split {cfg.split}, {rows[0]['episodes']} episodes per T",
        "",
        "| T | SR | SPL | soft-SPL | DTG (m) | mean switch step | false-switch rate |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['threshold']:.2f} | {r['success_rate']:.3f} [{r['sr_lo']:.3f}, {r['sr_hi']:.3f}] | "
            f"{r['spl']:.3f} [{r['spl_lo']:.3f}, {r['spl_hi']:.3f}] | {r['soft_spl']:.3f} [{r['soft_spl_lo']:.3f}, "
            f"{r['soft_spl_hi']:.3f}] | {r['dtg']:.2f} [{r['dtg_lo']:.2f}, {r['dtg_hi']:.2f}] | "
            f"{r['mean_switch_step']:.1f} | {r['false_switch_rate']:.3f} |"
        )
    atomic_write_text(out_dir / "sweep.md", "\n".join(md) + "\n")
    sweep_plot(out_dir / "sweep.png", rows)
    return rows
