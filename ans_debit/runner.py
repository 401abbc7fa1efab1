"""Running agents over episode sets: run directories, resume, worker processes, sweeps.

A run directory holds

- ``config.json``: the complete resolved ``RunConfig`` (``ans_debit.config``), including the episode
  set's content hashes and the number of episodes actually run;
- ``episodes.jsonl``: one line per finished episode, appended and flushed (episodes run scene by scene);
- ``summary.json`` / ``summary.md``: written atomically, also on Ctrl-C and SIGTERM with what is done;
- ``.lock``: present while one process writes the directory (``rundir.RunLock``).

``--resume`` resolves the config again and refuses a run whose complete config or episode set differs
(naming the first differing key), reads ``episodes.jsonl`` strictly (``rundir.read_records``) and runs
only the missing episodes; the summary is computed over all episodes in episode order, so a resumed run
ends with the same summary as an uninterrupted one. Every episode's randomness comes from (seed, episode
index) alone, so ``--workers N`` gives the same lines as one process.

Progress bars show on a terminal only (tqdm's ``disable=None``), so logs and pipes get the results alone.

Episode files given by the user are checked before anything is written (``sim.episode_checks``): the
file itself, then every selected episode on its scene. The shipped sets are checked by the test suite.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .config import ADDED_KEYS, CONFIG_VERSION, RunConfig, check
from .configtools import ConfigError, first_difference, from_dict, to_dict
from .episode_sets import content_sha256, stratified_order, train_episodes
from .errors import Terminated, UserError, uninterrupted
from .metrics import episode_metrics, summarize
from .rundir import RunLock, atomic_write_text, dumps, finite_or_none, read_records
from .sim.episodes import Episode

FALSE_SWITCH_VISIBILITY = 0.02
"""A switch is false when the true visibility v* at the switch step is below this (less than one of
DEBiT's 49 patches visible): the goal was not actually in view."""

__all__ = ["RunConfig", "UserError", "resolve", "run_episodes", "run_sweep", "parse_thresholds"]


# ---------------------------------------------------------------------------------- episodes
def _load_set(cfg: RunConfig) -> list[Episode]:
    from .envs import shipped_episodes
    from .sim.episode_checks import file_problems, summarize_problems

    e = cfg.episodes
    if e.file is not None:
        eps, probs = file_problems(e.file, e.task)
        if probs:
            raise UserError(summarize_problems(probs, e.file))
        return eps
    if e.split == "train":
        return train_episodes(e.num_episodes or 100, cfg.seed, e.task)
    try:
        return shipped_episodes(e.split, e.task)
    except ValueError as err:
        raise UserError(str(err)) from None


def _check_on_scenes(cfg: RunConfig, episodes: list[Episode], show_progress: bool) -> None:
    from .sim.episode_checks import scene_problems, summarize_problems
    from .sim.scenes import load_scene

    e = cfg.episodes
    with tqdm(total=len(episodes), desc="checking episodes", unit="ep", disable=None if show_progress else True) as bar:
        probs = scene_problems(
            episodes,
            e.file,
            lambda sid: load_scene(sid, up=e.up, scenes_dir=e.scenes_dir),
            e.geodesic_tolerance_m,
            e.geodesic_tolerance_rel,
            progress=bar.update,
        )
    if probs:
        raise UserError(summarize_problems(probs, e.file))


def resolve(cfg: RunConfig, show_progress: bool = False) -> tuple[RunConfig, list[Episode]]:
    """Check ``cfg``, select its episodes (stratified order, ``episode_sets``) and record the resolved
    fields (set size, count, hashes). Nothing is written."""
    from .sim.meshio import SceneLoadError
    from .sim.scenes import resolve_scene_path

    try:
        check(cfg)
    except ConfigError as err:
        raise UserError(str(err)) from None
    e = cfg.episodes
    if e.file is not None and e.split is not None:
        cfg = replace(cfg, episodes=replace(e, split=None))
        e = cfg.episodes
    full = _load_set(cfg)
    n = len(full) if e.num_episodes is None else e.num_episodes
    if n > len(full):
        where = f"'{e.file}'" if e.file else f"the {e.task} {e.split} set"
        raise UserError(
            f"--episodes {n} asks for more episodes than {where} holds ({len(full)}); ask for at most "
            f"{len(full)}, or leave --episodes out to run them all"
        )
    selected = stratified_order(full)[:n]
    for spec in sorted({ep.scene_id for ep in selected}):  # cheap: names only
        try:
            resolve_scene_path(spec, e.scenes_dir)
        except SceneLoadError as err:
            raise UserError(str(err)) from None
    if e.file is not None:
        _check_on_scenes(cfg, selected, show_progress)
    resolved = replace(
        e,
        set_size=len(full),
        count=n,
        set_sha256=content_sha256(full),
        selected_sha256=content_sha256(selected),
    )
    cfg = replace(cfg, episodes=resolved)
    if cfg.agent.perception == "debit":
        cfg = replace(
            cfg,
            agent=replace(
                cfg.agent, debit=replace(cfg.agent.debit, checkpoint_sha256=_checkpoint_sha(cfg.agent.debit.checkpoint))
            ),
        )
    a = cfg.agent
    if a.perception == "debit" and a.debit.range_calibration:
        from perception.calibration import CalibrationError, load

        try:
            load(a.debit.range_calibration)
        except CalibrationError as err:
            raise UserError(str(err)) from None
        from .training import _file_sha

        a = replace(a, debit=replace(a.debit, range_calibration_sha256=_file_sha(Path(a.debit.range_calibration))))
    if a.kind == "ans" and a.perception == "oracle" and a.oracle.profile:
        from .noise_profile import ProfileError, read_profile

        try:
            read_profile(a.oracle.profile)
        except ProfileError as err:
            raise UserError(str(err)) from None
        from .training import _file_sha

        a = replace(a, oracle=replace(a.oracle, profile_sha256=_file_sha(Path(a.oracle.profile))))
    if a.kind == "ans" and a.mapper == "learned":
        sha = _mapping_checkpoint_sha(a.learned.checkpoint, "mapper.safetensors", "mapper", cfg)
        a = replace(a, learned=replace(a.learned, checkpoint_sha256=sha))
    if a.kind == "ans" and a.pose == "corrected" and a.correction.estimator:
        sha = _mapping_checkpoint_sha(a.correction.estimator_checkpoint, "pose-estimator.safetensors", "pose", cfg)
        a = replace(a, correction=replace(a.correction, estimator_sha256=sha))
    return replace(cfg, agent=a), selected


def _mapping_checkpoint_sha(path: str | None, default: str, kind: str, cfg: RunConfig) -> str:
    """SHA-256 of a learned mapper's or pose estimator's checkpoint (and its JSON), after checking that it
    loads and (mapper) fits the camera; a one-line error otherwise, before anything is written."""
    from mapping.checkpoints import WEIGHTS, load_model, resolve
    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig
    from perception.checkpoints import CheckpointError

    from .training import _file_sha

    try:
        p = resolve(path, WEIGHTS / default)
        if kind == "mapper":
            from .components import LearnedMapper, LearnedMapperSettings

            # loads it (once per process: the episodes reuse it) and checks it against the camera
            LearnedMapper(LearnedMapperSettings(checkpoint=str(p), threads=0), cfg.env.camera)
        else:
            load_model(p, "pose", PoseEstimatorConfig, PoseEstimator)
    except (CheckpointError, ValueError) as e:
        key = "agent.learned.checkpoint" if kind == "mapper" else "agent.correction.estimator_checkpoint"
        raise UserError(f"{e} (another one: --set {key}=FILE)") from None
    return _file_sha(p) + _file_sha(p.with_suffix(".json"))[:16]


def _checkpoint_sha(path: str | None) -> str:
    """SHA-256 of a checkpoint file (None: the shipped one; and of the JSON config beside ours); a one-line
    error if unreadable."""
    import hashlib

    from perception.checkpoints import CheckpointError, read, resolve

    try:
        p = resolve(path)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    if not p.is_file():
        raise UserError(f"checkpoint '{p}' does not exist")
    h = hashlib.sha256()
    for f in (p, p.with_suffix(".json")) if p.suffix == ".safetensors" else (p,):
        try:
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        except OSError as e:
            raise UserError(f"cannot read checkpoint '{f}': {e.strerror}") from None
    try:  # a checkpoint that does not load is refused before anything is written
        read(p)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    return h.hexdigest()


# ------------------------------------------------------------------------------ one episode
_ENV_CACHE: dict = {}


def make_agent(cfg: RunConfig):
    from .agent import ANSAgent
    from .oracle import ShortestPathAgent

    if cfg.agent.kind == "shortest-path":
        return ShortestPathAgent(cfg.agent.shortest_path)
    return ANSAgent(cfg.agent, cfg.env.camera, task=cfg.episodes.task)


def _env_for(cfg: RunConfig, depth_sensor: bool):
    from .envs import ImageNavEnv, InstanceImageNavEnv

    e = cfg.episodes
    key = (e.task, e.scenes_dir, e.up, cfg.env, depth_sensor)
    if key not in _ENV_CACHE:
        _ENV_CACHE.clear()
        cls = InstanceImageNavEnv if e.task == "instance_imagenav" else ImageNavEnv
        _ENV_CACHE[key] = cls(
            episodes=[],
            split=None,
            scenes_dir=e.scenes_dir,
            up=e.up,
            camera=cfg.env.camera,
            motion=cfg.env.motion,
            odometry=cfg.env.odometry,
            success_distance_m=cfg.env.success_distance_m,
            depth_sensor=depth_sensor,
        )
    return _ENV_CACHE[key]


def episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


DRIFT_EVERY = 100
"""Pose errors are recorded every this many steps (``Tracker``)."""


class Tracker:
    """The evaluator's view of an episode's localisation and mapping (nothing of it reaches the agent):

    - every ``DRIFT_EVERY`` steps, the position (m) and heading (deg) error of the agent's pose estimate
      and of the raw odometry reading against the true pose (``pose_error_m`` / ``_deg``,
      ``odometry_error_m`` / ``_deg``: lists, entry k at step 100 (k + 1));
    - a shadow map: the depth projection registered at the true pose (what the agent truly saw); at the end
      ``map_obstacle_iou`` = IoU of the agent's obstacle cells (within its explored area, dilated by a cell)
      and the scene's true obstacles within the shadow's explored area (dilated by a cell), and the
      explored areas of the agent's map and of the shadow (m^2) and their difference."""

    def __init__(self, cfg: RunConfig):
        from mapping.global_map import GlobalMap

        self.cfg = cfg
        # what the agent truly saw: the depth projection at the true pose, merged by maximum whatever the
        # agent's own fusion rule
        self.shadow = GlobalMap.centred(replace(cfg.agent.map, fusion="max"))
        self.truth = None
        self.errors: dict[str, list] = {
            k: [] for k in ("pose_error_m", "pose_error_deg", "odometry_error_m", "odometry_error_deg")
        }

    def before_act(self, env, obs) -> None:
        from mapping.projection import project_depth

        self.truth = env.episode_frame_pose()
        self.reading = obs["pose"]
        cam = self.cfg.env.camera
        pitch = math.radians(cam.pitch_deg)  # as the depth mapper: the navigator does not tilt its camera
        ego = project_depth(obs["depth"], cam.hfov_deg, cam.height_m, self.cfg.agent.projection, pitch)
        self.shadow.grow_to_hold(self.truth, self.cfg.agent.map)
        self.shadow.register(ego, self.truth, self.cfg.agent.projection.resolution_m)

    def after_act(self, agent, step: int) -> None:
        if (step + 1) % DRIFT_EVERY or agent.last_pose is None:
            return
        t = self.truth
        for key, (x, z, yaw) in (("pose", agent.last_pose), ("odometry", self.reading)):
            self.errors[f"{key}_error_m"].append(round(math.hypot(float(x) - t.x, float(z) - t.z), 4))
            dyaw = math.degrees(math.remainder(float(yaw) - t.yaw, 2 * math.pi))
            self.errors[f"{key}_error_deg"].append(round(abs(dyaw), 3))

    def seen_on(self, spec) -> np.ndarray:
        """(rows, cols) bool over ``spec``: the cells the agent truly saw (the shadow map's explored area)."""
        rows, cols = np.mgrid[0 : spec.rows, 0 : spec.cols]
        x, z = spec.cell_to_world(rows, cols)
        r, c = self.shadow.spec.world_to_cell(x, z)
        ok = self.shadow.spec.in_bounds(r, c)
        seen = np.zeros(spec.shape, bool)
        seen[ok] = self.shadow.explored[r[ok], c[ok]] > 0.5
        return seen

    def record(self, env, agent) -> dict:
        import cv2

        from .privileged import EnvPrivileged

        gmap = agent.map
        spec, res = gmap.spec, gmap.spec.resolution_m
        seen = self.seen_on(spec)
        k = np.ones((3, 3), np.uint8)
        true_obst = (EnvPrivileged(env).obstacle_map(spec) > 0.5) & (cv2.dilate(seen.astype(np.uint8), k) > 0)
        explored = gmap.explored > 0.5
        pred = (gmap.obstacle > 0.5) & (cv2.dilate(explored.astype(np.uint8), k) > 0)
        union = int((pred | true_obst).sum())
        area = res * res
        return {
            **self.errors,
            "map_obstacle_iou": float((pred & true_obst).sum() / union) if union else None,
            "explored_area_m2": round(float(explored.sum() * area), 3),
            "true_explored_area_m2": round(float((self.shadow.explored > 0.5).sum() * area), 3),
        }


def run_one(cfg: RunConfig, index: int, ep: Episode, recorder=None) -> dict:
    """Run episode ``index`` and return its record (the line written to episodes.jsonl). The agent sees
    only its sensors; the privileged handle goes to it only when an oracle component is configured."""
    from .components import is_oracle_config
    from .privileged import EnvPrivileged

    agent = make_agent(cfg)
    env = _env_for(cfg, True)  # the evaluator's shadow map reads depth; the agent only its own sensors
    s = episode_seed(cfg.seed, index)
    obs, info = env.reset(seed=s, options={"episode": ep})
    agent.reset(s, EnvPrivileged(env) if is_oracle_config(cfg.agent) else None)
    if recorder is not None:
        recorder.begin_episode(index, env, agent, cfg)
    d0 = info["geodesic_distance"]
    stopped, steps = False, 0
    switch_vis = None
    track = Tracker(cfg) if hasattr(agent, "map") else None
    while steps < cfg.env.max_steps:
        if track is not None:
            track.before_act(env, obs)
        a = agent.act({k: obs[k] for k in agent.sensors})
        if track is not None:
            track.after_act(agent, steps)
        if getattr(agent, "switch_step", None) is not None and switch_vis is None:
            switch_vis = float(env.goal_labels()["visibility"])  # the evaluator's view, not the agent's
        if recorder is not None:
            recorder.log_step(steps, obs, info, agent, a)
        obs, reward, terminated, truncated, info = env.step(a)
        steps += 1
        if terminated:
            stopped = True
            break
    m = episode_metrics(stopped, d0, info["geodesic_distance"], info["path_length"], steps, cfg.env.success_distance_m)
    mode = getattr(agent, "mode", None)
    rec = {
        "index": index,
        "episode_id": ep.episode_id,
        "scene_id": ep.scene_id,
        "difficulty": ep.difficulty,
        "geodesic_distance": ep.geodesic_distance,
        "start_geodesic_distance": d0,
        "called_stop": stopped,
        **m._asdict(),
        "switch_step": getattr(agent, "switch_step", None),
        "switch_true_visibility": switch_vis,
        "false_switch": None if switch_vis is None else bool(switch_vis < FALSE_SWITCH_VISIBILITY),
        "wrong_stop": bool(stopped and not m.success),
        "rejected_places": getattr(agent, "rejections", None),
        "final_mode": None if mode is None else str(mode.value if hasattr(mode, "value") else mode),
        "object_error_m": _object_error(env, agent),
        **(track.record(env, agent) if track is not None else {}),
    }
    rec = finite_or_none(rec)
    if recorder is not None:
        recorder.end_episode(rec)
    return rec


def _object_error(env, agent) -> float | None:
    """Instance-ImageNav, the evaluator's view: how far the agent's goal estimate at the episode's end lies
    from the goal object's true footprint (metres); None for ImageNav or without an estimate."""
    from mapping.frames import Pose2D

    from .sim.motion import from_episode_frame

    fused = getattr(agent, "fused", None)
    if fused is None or not hasattr(env, "goal_object_footprint"):
        return None
    wx, wz, _ = from_episode_frame(env.start_pose, Pose2D(float(fused[0]), float(fused[1]), 0.0))
    cells = np.argwhere(env.goal_object_footprint())
    if not len(cells):
        return None
    x, z = env.grid.spec.cell_to_world(cells[:, 0], cells[:, 1])
    return float(np.sqrt((x - wx) ** 2 + (z - wz) ** 2).min())


_WORKER_CFG: RunConfig | None = None


def _worker_init(cfg_dict: dict) -> None:
    from .pairs import worker_signals

    global _WORKER_CFG
    worker_signals()  # the parent handles Ctrl-C and terminates the pool
    _WORKER_CFG = from_dict(RunConfig, cfg_dict)


def _worker_run(job):
    index, ep_dict = job
    return run_one(_WORKER_CFG, index, Episode.from_habitat(ep_dict))


# ---------------------------------------------------------------------------------- a run
def summarize_run(records: list[dict], cfg: RunConfig) -> dict:
    """The summary over ``records`` (episode order), JSON-ready: null where a value does not exist."""
    records = sorted(records, key=lambda r: r["index"])
    s = summarize(records)
    switched = [r for r in records if r.get("switch_step") is not None]
    s["switched_fraction"] = len(switched) / len(records) if records else None
    s["mean_switch_step"] = float(np.mean([r["switch_step"] for r in switched])) if switched else None
    fs = [r["false_switch"] for r in switched if r.get("false_switch") is not None]
    s["false_switch_rate"] = float(np.mean(fs)) if fs else None
    # STOP called farther than the success distance, over all episodes (a wrong STOP ends the episode)
    ws = [bool(r["wrong_stop"]) for r in records if r.get("wrong_stop") is not None]
    s["wrong_stop_rate"] = float(np.mean(ws)) if ws else None
    s.update(localisation_summary(records))
    s["config"] = to_dict(cfg)
    return finite_or_none(s)


def localisation_summary(records: list[dict]) -> dict:
    """Drift (mean error at step 100, over the episodes that lasted that long; m and deg) of the agent's pose
    and of raw odometry, and the mean map figures (``Tracker``)."""
    out: dict = {}
    for key in ("pose_error_m", "pose_error_deg", "odometry_error_m", "odometry_error_deg"):
        v = [r[key][0] for r in records if r.get(key)]
        out[f"{key.replace('_error', '_drift')}_per_100"] = float(np.mean(v)) if v else None
    out["drift_episodes"] = sum(1 for r in records if r.get("pose_error_m"))
    iou = [r["map_obstacle_iou"] for r in records if r.get("map_obstacle_iou") is not None]
    out["map_obstacle_iou"] = float(np.mean(iou)) if iou else None
    err = [
        r["explored_area_m2"] - r["true_explored_area_m2"]
        for r in records
        if r.get("explored_area_m2") is not None and r.get("true_explored_area_m2") is not None
    ]
    out["explored_area_error_m2"] = float(np.mean(err)) if err else None
    out["explored_area_abs_error_m2"] = float(np.mean(np.abs(err))) if err else None
    return out


def write_summary(out_dir: Path, records: list[dict], cfg: RunConfig) -> dict:
    summary = summarize_run(records, cfg)
    atomic_write_text(out_dir / "summary.json", dumps(summary, indent=2) + "\n")
    atomic_write_text(out_dir / "summary.md", summary_markdown(summary))
    return summary


def _is_empty(d: Path) -> bool:
    if d.exists() and not d.is_dir():
        raise UserError(f"'{d}' is a file, not a run directory; choose another --out")
    return not d.exists() or not any(p.name != ".lock" for p in d.iterdir())


def _check_config_file(cfg_path: Path, cfg: RunConfig) -> None:
    """Refuse to continue a run directory made with another complete config (first differing key)."""
    try:
        old = json.loads(cfg_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"'{cfg_path}' is not a readable config ({e}); choose another --out") from None
    if not isinstance(old, dict) or old.get("version") != CONFIG_VERSION:
        ver = old.get("version", 1) if isinstance(old, dict) else "?"
        raise UserError(
            f"'{cfg_path}' has config version {ver}, this ans-debit writes version {CONFIG_VERSION}; "
            f"continue it with the ans-debit that made it, or start a new --out"
        )
    added = dict(ADDED_KEYS)
    if old.get("episodes", {}).get("task") == "instance_imagenav" and "instance" not in old.get("agent", {}):
        if cfg.agent.instance.object != "camera":
            raise UserError(
                f"--resume: '{cfg_path}' is an Instance-ImageNav run made before agent.instance existed (it "
                f"sought the goal camera); continue it with --set agent.instance.object=camera or choose another --out"
            )
        added["agent.instance.object"] = "camera"
    d = first_difference(old, to_dict(cfg), added=added)
    if d is not None:
        key, a, b = d
        raise UserError(
            f"--resume: '{cfg_path}' was made with other settings: {key} is {json.dumps(a)} there, "
            f"{json.dumps(b)} now; rerun with the same options or choose another --out"
        )


def _prepare(out_dir: Path, cfg: RunConfig, episodes: list[Episode], resume: bool) -> list[dict]:
    """(Under the lock.) Check or write config.json; return the finished records (repairing a torn line)."""
    cfg_path, jsonl = out_dir / "config.json", out_dir / "episodes.jsonl"
    if not resume and not _is_empty(out_dir):
        raise UserError(
            f"run directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    if cfg_path.exists():
        _check_config_file(cfg_path, cfg)
    elif jsonl.exists():
        raise UserError(f"'{out_dir}' has episodes.jsonl but no config.json: it cannot be resumed; use another --out")
    else:
        atomic_write_text(cfg_path, dumps(to_dict(cfg), indent=2) + "\n")
    records, rewrite = read_records(jsonl, episodes)
    if rewrite:
        atomic_write_text(jsonl, "".join(dumps(r) + "\n" for r in records))
    return records


def _execution_order(episodes: list[Episode], done: set[int]) -> list[tuple[int, Episode]]:
    """The missing episodes, scene by scene (scenes are generated once per process), in a fixed order."""
    first: dict[str, int] = {}
    for i, e in enumerate(episodes):
        first.setdefault(e.scene_id, i)
    todo = [(i, e) for i, e in enumerate(episodes) if i not in done]
    return sorted(todo, key=lambda ie: (first[ie[1].scene_id], ie[0]))


def run_episodes(
    cfg: RunConfig,
    out_dir: Path,
    workers: int = 1,
    resume: bool = False,
    recorder_factory=None,
    show_progress: bool = True,
) -> dict:
    """Run ``cfg`` into ``out_dir`` and return the summary (see the module docstring). ``recorder_factory``
    (called once the directory is checked and locked) makes the rerun recorder, if any. Ctrl-C and SIGTERM
    (``Terminated``) write the summary of the finished episodes and are re-raised."""
    if workers < 1:
        raise UserError(f"--workers must be at least 1, not {workers}")
    if recorder_factory is not None and workers > 1:
        raise UserError("a rerun recording (--rrd/--spawn) is made by one process; use --workers 1 with it")
    cfg, episodes = resolve(cfg, show_progress)
    out_dir = Path(out_dir)
    if not resume and not _is_empty(out_dir):
        raise UserError(
            f"run directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to run directory '{out_dir}': {e.strerror}") from None
    with RunLock(out_dir):
        records = _prepare(out_dir, cfg, episodes, resume)
        recorder = recorder_factory() if recorder_factory is not None else None
        try:
            interrupted = _run_missing(cfg, out_dir, episodes, records, workers, recorder, show_progress)
        finally:
            if recorder is not None:
                recorder.close()
        with uninterrupted():  # a signal now is raised once the summary is written
            summary = write_summary(out_dir, records, cfg) if records else {"episodes": 0}
    if interrupted is not None:
        raise interrupted
    return summary


def _run_missing(cfg, out_dir, episodes, records, workers, recorder, show_progress):
    """Run the episodes not in ``records`` (appending to them and to episodes.jsonl); returns the
    interruption (KeyboardInterrupt / Terminated) if one stopped the run, else None."""
    from .sim.meshio import SceneLoadError
    from .workers import OrderedPool

    jsonl = out_dir / "episodes.jsonl"
    todo = _execution_order(episodes, {r["index"] for r in records})
    bar = tqdm(
        total=len(episodes), initial=len(records), desc="episodes", unit="ep", disable=None if show_progress else True
    )
    pool = None
    try:
        with bar, open(jsonl, "a") as f:
            if workers == 1 or len(todo) <= 1:
                results = (run_one(cfg, i, e, recorder) for i, e in todo)
            else:
                pool = OrderedPool(workers, initializer=_worker_init, initargs=(to_dict(cfg),))
                results = pool.imap(_worker_run, [(i, e.to_habitat()) for i, e in todo])
            for rec in results:
                try:
                    f.write(dumps(rec) + "\n")
                    f.flush()
                except OSError as e:
                    raise UserError(
                        f"cannot write '{jsonl}': {e.strerror}; the finished episodes are kept, continue with --resume"
                    ) from None
                records.append(rec)
                bar.update(1)
                bar.set_postfix(SR=f"{sum(r['success'] for r in records) / len(records):.2f}")
    except (KeyboardInterrupt, Terminated) as e:
        return e
    except SceneLoadError as e:
        raise UserError(str(e)) from None
    finally:
        if pool is not None:
            pool.close()
    return None


def _fmt(s: dict, k: str) -> str:
    v, ci = s.get(k), s.get(f"{k}_ci95")
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    lo, hi = ci if ci else (None, None)
    if lo is None or hi is None:
        return f"{v:.3f}"
    return f"{v:.3f} [{lo:.3f}, {hi:.3f}]"


def _num(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def summary_markdown(summary: dict) -> str:
    rows = [("all", summary)] + list(summary.get("by_difficulty", {}).items())
    lines = ["| subset | episodes | SR | SPL | soft-SPL | DTG (m) |", "|---|---|---|---|---|---|"]
    for name, s in rows:
        lines.append(
            f"| {name} | {s['episodes']} | {_fmt(s, 'success_rate')} | {_fmt(s, 'spl')} | "
            f"{_fmt(s, 'soft_spl')} | {_fmt(s, 'distance_to_goal')} |"
        )
    cfg = summary.get("config", {})
    a, e = cfg.get("agent", {}), cfg.get("episodes", {})
    where = e.get("file") or f"split {e.get('split')}"
    head = (
        f"# Run summary\n\nagent {a.get('kind')}, mapper {a.get('mapper')}, pose {a.get('pose')}, perception "
        f"{a.get('perception')}, T = {a.get('switch', {}).get('threshold')}, {e.get('task')} {where}, "
        f"{e.get('count')} of {e.get('set_size')} episodes, seed {cfg.get('seed')}\n\n"
        "Means with 95% intervals (Wilson for SR, bootstrap for the others).\n\n"
    )
    tail = (
        f"\nswitched in {_num(summary.get('switched_fraction'), '.3f')} of the episodes, mean switch step "
        f"{_num(summary.get('mean_switch_step'), '.1f')}, false-switch rate "
        f"{_num(summary.get('false_switch_rate'), '.3f')}, wrong-STOP rate "
        f"{_num(summary.get('wrong_stop_rate'), '.3f')}\n"
    )
    return head + "\n".join(lines) + "\n" + tail


# -------------------------------------------------------------------------------------- sweeps
MAX_THRESHOLDS = 1000


def parse_thresholds(spec: str) -> list[float]:
    """``lo:hi:step`` (inclusive) or a comma list; every T in [0, 1], no duplicates."""
    try:
        if ":" in spec:
            parts = spec.split(":")
            if len(parts) != 3:
                raise ValueError
            lo, hi, st = (float(x) for x in parts)
            if not all(math.isfinite(v) for v in (lo, hi, st)):
                raise ValueError
            if st <= 0:
                raise UserError(f"--thresholds '{spec}': the step must be positive, not {st:g}")
            if hi < lo:
                raise UserError(f"--thresholds '{spec}': the range is empty (lo {lo:g} > hi {hi:g}); write lo:hi:step")
            n = int(math.floor((hi - lo) / st + 1e-9)) + 1
            if n > MAX_THRESHOLDS:
                raise UserError(f"--thresholds '{spec}' gives {n} thresholds; at most {MAX_THRESHOLDS}")
            ts = [round(lo + k * st, 6) for k in range(n)]
        else:
            ts = [float(x) for x in spec.split(",") if x.strip()]
            if any(not math.isfinite(t) for t in ts):
                raise ValueError
    except ValueError:
        raise UserError(f"--thresholds '{spec}' is not lo:hi:step (e.g. 0.1:0.9:0.1) or a list (0.2,0.5,0.8)") from None
    if not ts:
        raise UserError(f"--thresholds '{spec}' gives no threshold")
    bad = [t for t in ts if not 0.0 <= t <= 1.0]
    if bad:
        raise UserError(f"thresholds {', '.join(f'{t:g}' for t in bad)} are outside [0, 1]")
    seen: dict[float, float] = {}
    for t in ts:
        key = round(t, 6)  # what a directory name can tell apart
        if key in seen:
            if seen[key] == t:
                raise UserError(f"--thresholds '{spec}' lists T = {t:g} twice")
            raise UserError(
                f"--thresholds '{spec}': {seen[key]!r} and {t!r} are closer than 1e-6 and cannot be told apart"
            )
        seen[key] = t
    return ts


def threshold_name(t: float) -> str:
    """The sub-run directory of threshold t: ``T_0.50`` (two decimals where they are exact, up to six
    otherwise: ``T_0.501``), so distinct thresholds never share a directory."""
    s = f"{t:.2f}"
    if float(s) != round(t, 6):
        s = f"{t:.6f}".rstrip("0")
    return f"T_{s}"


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
    "wrong_stop_rate",
]


def _sweep_row(t: float, s: dict) -> dict:
    def ci(k, j):
        c = s.get(f"{k}_ci95")
        return c[j] if c else None

    return {
        "threshold": t,
        "episodes": s["episodes"],
        "success_rate": s.get("success_rate"),
        "sr_lo": ci("success_rate", 0),
        "sr_hi": ci("success_rate", 1),
        "spl": s.get("spl"),
        "spl_lo": ci("spl", 0),
        "spl_hi": ci("spl", 1),
        "soft_spl": s.get("soft_spl"),
        "soft_spl_lo": ci("soft_spl", 0),
        "soft_spl_hi": ci("soft_spl", 1),
        "dtg": s.get("distance_to_goal"),
        "dtg_lo": ci("distance_to_goal", 0),
        "dtg_hi": ci("distance_to_goal", 1),
        "mean_switch_step": s.get("mean_switch_step"),
        "false_switch_rate": s.get("false_switch_rate"),
        "switched_fraction": s.get("switched_fraction"),
        "wrong_stop_rate": s.get("wrong_stop_rate"),
    }


def _csv_cell(v) -> str:
    if v is None:
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def run_sweep(
    cfg: RunConfig,
    thresholds: list[float],
    out_dir: Path,
    workers: int = 1,
    resume: bool = False,
    show_progress: bool = True,
    recorder_factory=None,
) -> list[dict]:
    """One run per threshold under ``out_dir/T_<t>`` (``threshold_name``); then sweep.csv, sweep.md and
    sweep.png. ``sweep.json`` records the base config and the thresholds; ``--resume`` refuses others.
    ``recorder_factory(t, name)``, if given, makes each threshold's rerun recorder (``name`` = T_<t>)."""
    from viz.figures import sweep_plot

    out_dir = Path(out_dir)
    if not resume and not _is_empty(out_dir):
        raise UserError(
            f"sweep directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    base, _ = resolve(cfg)
    meta = {"thresholds": thresholds, "config": to_dict(base)}
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to sweep directory '{out_dir}': {e.strerror}") from None
    with RunLock(out_dir):
        meta_path = out_dir / "sweep.json"
        if meta_path.exists():
            try:
                old = json.loads(meta_path.read_text())
            except (OSError, ValueError) as e:
                raise UserError(f"'{meta_path}' is not readable ({e}); choose another --out") from None
            added = {f"config.{k}": v for k, v in ADDED_KEYS.items()}
            d = first_difference({k: old.get(k) for k in ("config", "thresholds")}, meta, added=added)
            if d is not None:
                raise UserError(
                    f"--resume: '{meta_path}' was made with other settings: {d[0]} is {json.dumps(d[1])} there, "
                    f"{json.dumps(d[2])} now; rerun with the same options or choose another --out"
                )
        else:
            atomic_write_text(meta_path, dumps(meta, indent=2) + "\n")
        rows = []
        for t in thresholds:
            sub = out_dir / threshold_name(t)
            if show_progress:
                print(f"threshold {t:g} -> {sub}")
            tcfg = replace(cfg, agent=replace(cfg.agent, switch=replace(cfg.agent.switch, threshold=t)))
            factory = None if recorder_factory is None else (lambda t=t: recorder_factory(t, threshold_name(t)))
            s = run_episodes(
                tcfg,
                sub,
                workers=workers,
                resume=resume or sub.exists(),
                recorder_factory=factory,
                show_progress=show_progress,
            )
            rows.append(_sweep_row(t, s))
        csv = (
            ",".join(SWEEP_COLUMNS)
            + "\n"
            + "".join(",".join(_csv_cell(r[c]) for c in SWEEP_COLUMNS) + "\n" for r in rows)
        )
        atomic_write_text(out_dir / "sweep.csv", csv)
        atomic_write_text(out_dir / "sweep.md", sweep_markdown(base, rows))
        sweep_plot(out_dir / "sweep.png", rows)
    return rows


def sweep_markdown(cfg: RunConfig, rows: list[dict]) -> str:
    a, e = cfg.agent, cfg.episodes
    md = [
        "# Threshold sweep",
        "",
        f"agent {a.kind}, mapper {a.mapper}, pose {a.pose}, perception {a.perception} (oracle noise "
        f"{a.oracle.noise}), {e.task} {e.file or 'split ' + str(e.split)}, {rows[0]['episodes']} episodes per T",
        "",
        "| T | SR | SPL | soft-SPL | DTG (m) | mean switch step | false-switch rate |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {threshold_name(r['threshold'])[2:]} | {_num(r['success_rate'], '.3f')} [{_num(r['sr_lo'], '.3f')}, "
            f"{_num(r['sr_hi'], '.3f')}] | {_num(r['spl'], '.3f')} [{_num(r['spl_lo'], '.3f')}, "
            f"{_num(r['spl_hi'], '.3f')}] | {_num(r['soft_spl'], '.3f')} [{_num(r['soft_spl_lo'], '.3f')}, "
            f"{_num(r['soft_spl_hi'], '.3f')}] | {_num(r['dtg'], '.2f')} [{_num(r['dtg_lo'], '.2f')}, "
            f"{_num(r['dtg_hi'], '.2f')}] | {_num(r['mean_switch_step'], '.1f')} | "
            f"{_num(r['false_switch_rate'], '.3f')} |"
        )
    return "\n".join(md) + "\n"
