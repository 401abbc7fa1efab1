"""Running agents over episode sets: run directories with config, per-episode lines and summaries.

A run directory holds ``config.json`` (enough to rerun), ``episodes.jsonl`` (one line per finished
episode, appended and flushed), ``summary.json`` and ``summary.md`` (written atomically).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from .metrics import episode_metrics, summarize
from .sim.episodes import Episode, read_episodes


class UserError(Exception):
    """A mistake in the command line or its inputs: printed as one line, exit status 2."""


@dataclass
class RunConfig:
    """Everything that decides a run's results."""

    agent: str = "shortest-path"
    task: str = "imagenav"
    split: str | None = "val"
    episodes_file: str | None = None
    num_episodes: int | None = None
    seed: int = 0
    max_steps: int = 1000
    odometry_noise: float = 1.0
    scenes_dir: str | None = None
    up: str = "y"
    extra: dict = field(default_factory=dict)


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


def select_episodes(cfg: RunConfig) -> list[Episode]:
    from .envs import shipped_episodes
    from .sim.episodes import EpisodeFileError

    if cfg.episodes_file:
        try:
            eps = read_episodes(cfg.episodes_file)
        except EpisodeFileError as e:
            raise UserError(str(e)) from None
    else:
        try:
            eps = shipped_episodes(cfg.split, cfg.task)
        except ValueError as e:
            raise UserError(str(e)) from None
    eps = interleave_by_scene(eps)
    if cfg.num_episodes is not None:
        if cfg.num_episodes < 1:
            raise UserError(f"--episodes must be at least 1, not {cfg.num_episodes}")
        eps = eps[: cfg.num_episodes]
    return eps


def run_episodes(cfg: RunConfig, out_dir: Path, show_progress: bool = True) -> dict:
    """Run ``cfg`` into ``out_dir`` (which must be new or empty) and return the summary."""
    from .envs import ImageNavEnv, InstanceImageNavEnv
    from .oracle import ShortestPathAgent
    from .sim.meshio import SceneLoadError
    from .sim.motion import OdometryConfig

    if cfg.agent != "shortest-path":
        raise UserError(f"unknown agent '{cfg.agent}'; this build has: shortest-path")
    from .sim.scenes import resolve_scene_path

    episodes = select_episodes(cfg)
    for spec in sorted({e.scene_id for e in episodes}):  # fail before anything is written
        try:
            resolve_scene_path(spec, cfg.scenes_dir)
        except SceneLoadError as e:
            raise UserError(str(e)) from None
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise UserError(f"run directory '{out_dir}' already exists and is not empty; choose another --out")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out_dir / "config.json", json.dumps(asdict(cfg), indent=2) + "\n")
    except OSError as e:
        raise UserError(f"cannot write to run directory '{out_dir}': {e.strerror}") from None
    env_cls = InstanceImageNavEnv if cfg.task == "instance_imagenav" else ImageNavEnv
    env = env_cls(
        episodes=episodes, scenes_dir=cfg.scenes_dir, up=cfg.up, odometry=OdometryConfig(noise_level=cfg.odometry_noise)
    )
    agent = ShortestPathAgent()
    records = []
    bar = tqdm(total=len(episodes), desc="episodes", unit="ep", disable=not show_progress)
    with bar, open(out_dir / "episodes.jsonl", "a") as f:
        for i, ep in enumerate(episodes):
            try:
                obs, info = env.reset(seed=cfg.seed * 100_003 + i, options={"episode": ep})
            except SceneLoadError as e:
                raise UserError(str(e)) from None
            agent.reset()
            d0 = info["geodesic_distance"]
            stopped, steps = False, 0
            while steps < cfg.max_steps:
                obs, reward, terminated, truncated, info = env.step(agent.act(env))
                steps += 1
                if terminated:
                    stopped = True
                    break
            m = episode_metrics(stopped, d0, info["geodesic_distance"], info["path_length"], steps)
            rec = {
                "episode_id": ep.episode_id,
                "scene_id": ep.scene_id,
                "difficulty": ep.difficulty,
                "geodesic_distance": ep.geodesic_distance,
                "called_stop": stopped,
                **m._asdict(),
            }
            f.write(json.dumps(rec) + "\n")
            f.flush()
            records.append(rec)
            bar.update(1)
            bar.set_postfix(SR=f"{sum(r['success'] for r in records) / len(records):.2f}")
    summary = summarize(records)
    summary["config"] = asdict(cfg)
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out_dir / "summary.md", summary_markdown(summary))
    return summary


def _fmt(s: dict, k: str) -> str:
    v, ci = s.get(k), s.get(f"{k}_ci95")
    if v is None:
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
    return (
        "# Run summary\n\nMeans with 95% intervals (Wilson for SR, bootstrap for the others).\n\n"
        + "\n".join(lines)
        + "\n"
    )
