"""The out-of-distribution report (``ans-debit eval generalization``): the default pipeline and its oracle twins
side by side on scene sets that the learned parts were neither trained nor chosen on.

Scene sets (``--scenes``, comma-separated; each item is one set):

- ``procedural:v1/A-B`` (or one seed ``procedural:v1/S``): procedural apartments. Their episodes are drawn as
  ``episodes make-split --scene-ids`` draws them (apartment k of the set with seed + k, ``per_bin`` episodes per
  difficulty bin), and a run takes the first ``episodes`` of them in stratified order. ``ood`` stands for
  ``OOD_SEEDS``, 14 apartments outside every split (train 0-9,999, val 10,000-10,013, test 20,000-20,099).
- a mesh (.glb/.gltf/.obj/.ply, with ``up`` and ``scale``) or a ROS floor plan (.yaml): one scene, its episodes
  drawn by the project's own generator (``episodes generate``), ``episodes_per_scene`` of them.

Arms (``ARMS``): the default pipeline (DEBiT, learned mapper, corrected pose) and, with oracle perception, the
learned mapper on the corrected and on the true pose, the depth projection on the true pose, and the true map and
pose. Every arm runs the same episodes with the same seeds, so the rows differ by their components alone: the
learned mapper's cost is the gap to the depth projection, the goal detector's the gap between the default and
its oracle twin.

The output folder holds, per set, ``<set>/episodes.json.gz`` and ``<set>/set.json`` (how they were drawn: a
second call with other settings is refused) and one run directory per arm, ``<set>/<arm>/`` (``ans-debit run``'s:
``episodes.jsonl``, ``summary.json``, ...); the same command again continues whatever is missing. Over all of
them: ``report.json``, ``report.md`` (one table: SR, SPL, DTG with 95% intervals, switch, false-switch and
wrong-STOP rates, per-frame and per-episode map IoU, explored-area error, pose drift; the success rate as a share
of the true map and pose arm's) and ``report.png``. A failure seen there is re-run alone with the same seed by
``ans-debit run --episodes-file <set>/episodes.json.gz --episodes N --episode-ids ID --rrd FOLDER`` (the line
``report.md`` prints for every set).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..base.configtools import with_value
from ..base.errors import UserError
from ..base.rundir import atomic_write_text, dumps
from .config import RunConfig

OOD_SEEDS = (50_000, 50_013)
"""``ood``: procedural seeds 50,000-50,013, in no split (``sim.scenes.split_of`` says "unassigned")."""

ARMS: dict[str, tuple[str, dict]] = {
    "default": ("DEBiT, learned mapper, corrected pose (the default pipeline)", {}),
    "oracle": ("oracle perception, learned mapper, corrected pose", {"agent.perception": "oracle"}),
    "oracle-truepose": (
        "oracle perception, learned mapper, true pose",
        {"agent.perception": "oracle", "agent.pose": "gt"},
    ),
    "depth-truepose": (
        "oracle perception, depth projection, true pose",
        {"agent.perception": "oracle", "agent.mapper": "depth", "agent.pose": "gt"},
    ),
    "truemap": (
        "oracle perception, true map and true pose",
        {"agent.perception": "oracle", "agent.mapper": "gt", "agent.pose": "gt"},
    ),
}
"""Arm name -> (what it is, its overrides of the run config)."""

REFERENCE_ARM = "truemap"
"""The arm the success rates are divided by (``sr_share_of_truemap``)."""

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".yaml", ".yml")


@dataclass(frozen=True)
class SceneSet:
    """One set of the report: ``name`` (its folder), ``kind`` (procedural | mesh | floorplan), ``scenes`` (scene
    ids or file paths) and how its episodes are drawn."""

    name: str
    kind: str
    scenes: tuple[str, ...]
    up: str = "y"
    scale: float = 1.0


def parse_scene_sets(text: str, up: str = "y", scale: float = 1.0) -> list[SceneSet]:
    """``--scenes``: comma-separated items, each a set (module docstring); a one-line error for anything else."""
    from ..sim.procedural import SCENE_PREFIX, parse_seed_range, scene_id_for

    sets: list[SceneSet] = []
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        if item == "ood":
            item = f"{SCENE_PREFIX}{OOD_SEEDS[0]}-{OOD_SEEDS[1]}"
        try:
            rng = parse_seed_range(item)
        except ValueError as e:
            raise UserError(f"--scenes: {e} (or ood)") from None
        if rng is not None:
            version, lo, hi = rng
            name = f"procedural-{version}-{lo}" + (f"-{hi}" if hi != lo else "")
            sets.append(SceneSet(name, "procedural", tuple(scene_id_for(s, version) for s in range(lo, hi + 1))))
            continue
        path = Path(item)
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise UserError(
                f"--scenes: '{item}' is neither a procedural set ({SCENE_PREFIX}A-B, ood) nor a mesh or floor plan "
                f"({', '.join(MESH_SUFFIXES)})"
            )
        if not path.is_file():
            raise UserError(f"--scenes: '{item}' does not exist")
        kind = "floorplan" if path.suffix.lower() in (".yaml", ".yml") else "mesh"
        sets.append(SceneSet(path.stem, kind, (str(path.resolve()),), up, scale))
    if not sets:
        raise UserError("--scenes names no scene set; give procedural:v1/A-B, ood, or mesh / floor-plan files")
    names = [s.name for s in sets]
    for i, s in enumerate(sets):  # two files with one stem: number them
        if names.count(s.name) > 1:
            sets[i] = replace(s, name=f"{s.name}-{names[: i + 1].count(s.name)}")
    return sets


def parse_arms(text: str) -> list[str]:
    arms = [a.strip() for a in text.split(",") if a.strip()]
    bad = [a for a in arms if a not in ARMS]
    if bad or not arms:
        raise UserError(f"--arms: '{text}' is not a comma list of {', '.join(ARMS)}")
    if len(set(arms)) != len(arms):
        raise UserError("--arms names an arm twice")
    return arms


# ---------------------------------------------------------------------------------------- episodes
def draw_episodes(s: SceneSet, per_bin: int, per_scene: int, seed: int, progress=None) -> list:
    """The episodes of set ``s`` (module docstring), drawn by the project's own generator."""
    from ..sim.episodes import DEFAULT_BINS, EpisodeGenConfig, generate_episodes
    from ..sim.meshio import SceneLoadError
    from ..sim.render import Renderer
    from ..sim.scenes import load_scene

    eps = []
    for k, sid in enumerate(s.scenes):
        try:
            scene = load_scene(sid, up=s.up, scale=s.scale)
        except SceneLoadError as e:
            raise UserError(str(e)) from None
        n = per_bin * len(DEFAULT_BINS) if s.kind == "procedural" else per_scene
        prefix = f"{scene.meta['generator']}-{scene.meta['seed']}-" if s.kind == "procedural" else f"{s.name}-"
        try:
            eps += generate_episodes(
                scene, n, seed + k, EpisodeGenConfig(bins=DEFAULT_BINS), renderer=Renderer(scene), id_prefix=prefix
            )
        except ValueError as e:
            raise UserError(f"{sid}: {e}") from None
        if progress:
            progress(1)
    return eps


def set_episodes(s: SceneSet, folder: Path, per_bin: int, per_scene: int, seed: int, progress=None) -> Path:
    """``folder/episodes.json.gz`` of set ``s``: drawn once (``set.json`` records how); a folder drawn with other
    settings is refused in one line."""
    from ..sim.episodes import write_episodes

    spec = {"set": asdict(s), "per_bin": per_bin, "episodes_per_scene": per_scene, "seed": seed}
    if s.kind == "procedural":
        spec.pop("episodes_per_scene")
    else:
        spec.pop("per_bin")
    meta, file = folder / "set.json", folder / "episodes.json.gz"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"'{meta}' is not readable ({e}); use another --out") from None
        if old != json.loads(dumps(spec)):
            diff = next(k for k in sorted(set(old) | set(spec)) if old.get(k) != json.loads(dumps(spec)).get(k))
            raise UserError(
                f"'{folder}' holds the episodes of set '{s.name}' drawn with other settings ({diff} differs); "
                f"use another --out or the same settings"
            )
        if file.exists():
            return file
    folder.mkdir(parents=True, exist_ok=True)
    eps = draw_episodes(s, per_bin, per_scene, seed, progress)
    write_episodes(eps, file)
    atomic_write_text(meta, dumps(spec, indent=2) + "\n")
    return file


# ------------------------------------------------------------------------------------------ runs
def arm_config(base: RunConfig, arm: str, file: Path, s: SceneSet, episodes: int | None) -> RunConfig:
    """The run config of ``arm`` on set ``s``: ``base`` with the arm's overrides and the set's episodes."""
    cfg = base
    for key, value in ARMS[arm][1].items():
        cfg = with_value(cfg, key, value)
    e = replace(cfg.episodes, file=str(file), split=None, up=s.up, scale=s.scale, num_episodes=episodes, ids=None)
    return replace(cfg, episodes=e)


def run_report(
    base: RunConfig,
    sets: list[SceneSet],
    arms: list[str],
    out: Path,
    episodes: int = 56,
    per_bin: int = 2,
    per_scene: int = 8,
    seed: int = 0,
    workers: int = 1,
    show_progress: bool = True,
) -> dict:
    """Run every arm on every set into ``out`` (module docstring), then write the report; returns it. Runs that
    exist are continued, so the same call again finishes an interrupted report."""
    from tqdm import tqdm

    from ..sim.episodes import read_episodes
    from .runner import run_episodes

    out = Path(out)
    for s in sets:
        folder = out / s.name
        with tqdm(total=len(s.scenes), desc=f"{s.name}: episodes", disable=None if show_progress else True) as bar:
            file = set_episodes(s, folder, per_bin, per_scene, seed, bar.update)
        n = min(episodes, len(read_episodes(file)))
        for arm in arms:
            run = folder / arm
            cfg = arm_config(base, arm, file, s, n)
            run_episodes(cfg, run, workers=workers, resume=run.exists(), show_progress=show_progress)
    return write_report(out, sets, arms)


# ---------------------------------------------------------------------------------------- report
ROW_KEYS = (
    "episodes",
    "success_rate",
    "success_rate_ci95",
    "spl",
    "spl_ci95",
    "soft_spl",
    "distance_to_goal",
    "distance_to_goal_ci95",
    "switched_fraction",
    "mean_switch_step",
    "false_switch_rate",
    "wrong_stop_rate",
    "frame_obstacle_iou",
    "frame_explored_iou",
    "map_obstacle_iou",
    "explored_area_error_m2",
    "pose_drift_m_per_100",
    "pose_drift_deg_per_100",
)


def _row(folder: Path, s: SceneSet, arm: str) -> dict | None:
    p = folder / "summary.json"
    if not p.exists():
        return None
    summ = json.loads(p.read_text())
    row = {"set": s.name, "kind": s.kind, "arm": arm, **{k: summ.get(k) for k in ROW_KEYS}}
    recs = [json.loads(x) for x in (folder / "episodes.jsonl").read_text().splitlines() if x.strip()]
    row["false_switch_per_episode"] = sum(bool(r.get("false_switch")) for r in recs) / len(recs) if recs else None
    row["failed_ids"] = [r["episode_id"] for r in sorted(recs, key=lambda r: r["index"]) if not r["success"]]
    row["num_episodes"] = summ.get("config", {}).get("episodes", {}).get("num_episodes")
    return row


def report_rows(out: Path, sets: list[SceneSet], arms: list[str]) -> list[dict]:
    rows = []
    for s in sets:
        got = {a: _row(out / s.name / a, s, a) for a in arms}
        ref = got.get(REFERENCE_ARM)
        for a in arms:
            r = got[a]
            if r is None:
                continue
            base = ref["success_rate"] if ref else None
            r["sr_share_of_truemap"] = r["success_rate"] / base if base else None
            rows.append(r)
    return rows


def _f(v, fmt=".3f") -> str:
    return "-" if v is None else format(v, fmt)


def _ci(r: dict, k: str) -> str:
    v, ci = r.get(k), r.get(f"{k}_ci95")
    if v is None:
        return "-"
    return f"{v:.3f} [{ci[0]:.2f}, {ci[1]:.2f}]" if ci and None not in ci else f"{v:.3f}"


def report_markdown(rows: list[dict], sets: list[SceneSet], out: Path) -> str:
    lines = [
        "# Out-of-distribution report",
        "",
        "Every arm runs the same episodes with the same seeds (`ans_debit/runs/generalization.py`). SR: success rate "
        "(Wilson 95% interval); DTG: distance to goal at the end (m, bootstrap interval); switched: episodes whose "
        "detector switched to seek; false switch: switches where the goal was not in view, per episode; wrong STOP: "
        "STOP outside the success distance, per episode; frame IoU: the mapper's patch against the true occupancy "
        "of what the camera sees, per frame (obstacle / explored); map IoU: the episode map's obstacles against the "
        "truth; area error: explored m^2 minus what was truly seen; drift: pose error at step 100 (m / deg); "
        f"SR share: SR over the `{REFERENCE_ARM}` arm's.",
        "",
        "| set | arm | episodes | SR | SR share | SPL | DTG (m) | switched | false switch | wrong STOP | frame IoU "
        "(obst / expl) | map IoU | area error (m^2) | drift (m / deg) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [
            r["set"],
            r["arm"],
            str(r["episodes"]),
            _ci(r, "success_rate"),
            _f(r["sr_share_of_truemap"], ".2f"),
            _f(r["spl"]),
            _ci(r, "distance_to_goal"),
            _f(r["switched_fraction"], ".2f"),
            _f(r["false_switch_per_episode"], ".2f"),
            _f(r["wrong_stop_rate"], ".2f"),
            f"{_f(r['frame_obstacle_iou'])} / {_f(r['frame_explored_iou'])}",
            _f(r["map_obstacle_iou"]),
            _f(r["explored_area_error_m2"], "+.1f"),
            f"{_f(r['pose_drift_m_per_100'])} / {_f(r['pose_drift_deg_per_100'], '.2f')}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Arms:", ""]
    lines += [f"- `{a}`: {desc}" for a, (desc, _) in ARMS.items()]
    lines += ["", "Failed episodes, and how to watch one again (the same seed as here):", ""]
    for s in sets:
        fails = {r["arm"]: r["failed_ids"] for r in rows if r["set"] == s.name}
        n = next((r["num_episodes"] for r in rows if r["set"] == s.name), None)
        for arm, ids in fails.items():
            if ids:
                lines.append(f"- {s.name}, {arm}: {', '.join(ids)}")
        first = next((ids[0] for ids in fails.values() if ids), None)
        if first is not None:
            flags = (
                "" if s.kind == "procedural" else f" --up {s.up}" + (f" --scale {s.scale:g}" if s.scale != 1 else "")
            )
            lines.append(
                f"  `ans-debit run --episodes-file {out / s.name / 'episodes.json.gz'} --episodes {n}{flags} "
                f"--episode-ids {first} --rrd runs/watch-{first}` (and the arm's flags, e.g. --perception oracle)"
            )
    return "\n".join(lines) + "\n"


def write_report(out: Path, sets: list[SceneSet], arms: list[str]) -> dict:
    """report.json / report.md / report.png of whatever runs ``out`` holds."""
    from viz.figures import generalization_figure

    rows = report_rows(out, sets, arms)
    report = {"sets": [asdict(s) for s in sets], "arms": {a: ARMS[a][0] for a in arms}, "rows": rows}
    atomic_write_text(out / "report.json", dumps(report, indent=2) + "\n")
    atomic_write_text(out / "report.md", report_markdown(rows, sets, out))
    if rows:
        generalization_figure(out / "report.png", rows, [s.name for s in sets], arms)
    return report
