"""Running agents over episode sets: run directories, resume, worker processes (the evaluator's tracker
and the summaries are ``ans_debit.runs.evaluation``, sweeps ``ans_debit.runs.sweep``).

A run directory holds

- ``config.json``: the complete resolved ``RunConfig`` (``ans_debit.runs.config``), including the episode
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
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..base.configtools import first_difference, from_dict, to_dict
from ..base.errors import Terminated, UserError, WorkerError, raise_if_stop_requested, uninterrupted
from ..base.rundir import RunLock, atomic_write_text, dumps, finite_or_none, read_records
from ..base.workers import beat
from ..sim.episodes import Episode
from .config import ADDED_KEYS, CONFIG_VERSION, RunConfig
from .evaluation import FALSE_SWITCH_VISIBILITY, Tracker, _object_error, write_summary
from .metrics import episode_metrics
from .resolving import chosen_ids, resolve

__all__ = ["RunConfig", "UserError", "resolve", "run_episodes", "run_one"]


# ------------------------------------------------------------------------------ one episode
_ENV_CACHE: dict = {}


def make_agent(cfg: RunConfig):
    from ..agent.navigator import ANSAgent
    from ..agent.oracle import ShortestPathAgent

    if cfg.agent.kind == "shortest-path":
        return ShortestPathAgent(cfg.agent.shortest_path)
    return ANSAgent(cfg.agent, cfg.env.camera, task=cfg.episodes.task)


def new_env(cfg: RunConfig, depth_sensor: bool = True):
    """An environment for ``cfg``'s episodes (each ``reset`` is handed its episode). The evaluator's shadow
    map reads depth; the agent only its own sensors."""
    from ..sim.envs import ImageNavEnv, InstanceImageNavEnv

    e = cfg.episodes
    cls = InstanceImageNavEnv if e.task == "instance_imagenav" else ImageNavEnv
    return cls(
        episodes=[],
        split=None,
        scenes_dir=e.scenes_dir,
        up=e.up,
        scale=e.scale,
        camera=cfg.env.camera,
        motion=cfg.env.motion,
        odometry=cfg.env.odometry,
        success_distance_m=cfg.env.success_distance_m,
        depth_sensor=depth_sensor,
        mipmaps=cfg.env.mipmaps,
    )


def _env_for(cfg: RunConfig, depth_sensor: bool):
    e = cfg.episodes
    key = (e.task, e.scenes_dir, e.up, e.scale, cfg.env, depth_sensor)
    if key not in _ENV_CACHE:
        _ENV_CACHE.clear()
        _ENV_CACHE[key] = new_env(cfg, depth_sensor)
    return _ENV_CACHE[key]


def episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


class EpisodeRun:
    """One episode in progress: the agent, the environment, the evaluator's tracker and the loop's state.
    ``step()`` advances it by one action, ``record()`` gives its line once ``done``. The agent sees only its
    sensors; the privileged handle goes to it only when an oracle component is configured. A forking sweep
    (``ans_debit.runs.sweep``) copies a run between steps (``ans_debit.runs.forking``) and goes on with each copy."""

    def __init__(self, cfg: RunConfig, index: int, ep: Episode, recorder=None, env=None):
        from ..agent.components import is_oracle_config
        from ..sim.privileged import EnvPrivileged

        self.cfg, self.index, self.ep, self.recorder = cfg, index, ep, recorder
        self.agent = make_agent(cfg)
        self.env = env if env is not None else _env_for(cfg, True)  # episodes in lockstep bring their own
        s = episode_seed(cfg.seed, index)
        self.obs, self.info = self.env.reset(seed=s, options={"episode": ep})
        self.agent.reset(s, EnvPrivileged(self.env) if is_oracle_config(cfg.agent) else None)
        if recorder is not None:
            recorder.begin_episode(index, self.env, self.agent, cfg)
        self.d0 = self.info["geodesic_distance"]
        self.stopped, self.steps, self.switch_vis = False, 0, None
        self.track = Tracker(cfg) if hasattr(self.agent, "map") else None

    @property
    def done(self) -> bool:
        return self.stopped or self.steps >= self.cfg.env.max_steps

    def step(self) -> None:
        beat()  # the worker watchdog's heartbeat (a no-op outside a worker)
        agent, env, obs = self.agent, self.env, self.obs
        if self.track is not None:
            self.track.before_act(env, obs)
        a = agent.act({k: obs[k] for k in agent.sensors})
        if self.track is not None:
            self.track.after_act(agent, self.steps)
        if getattr(agent, "switch_step", None) is not None and self.switch_vis is None:
            self.switch_vis = float(env.goal_labels()["visibility"])  # the evaluator's view, not the agent's
        if self.recorder is not None:
            self.recorder.log_step(self.steps, obs, self.info, agent, a)
        self.obs, _, terminated, _, self.info = env.step(a)
        self.steps += 1
        self.stopped = bool(terminated)

    def record(self) -> dict:
        cfg, ep, agent, env, info = self.cfg, self.ep, self.agent, self.env, self.info
        m = episode_metrics(
            self.stopped,
            self.d0,
            info["geodesic_distance"],
            info["path_length"],
            self.steps,
            cfg.env.success_distance_m,
        )
        mode = getattr(agent, "mode", None)
        sv = self.switch_vis
        rec = {
            "index": self.index,
            "episode_id": ep.episode_id,
            "scene_id": ep.scene_id,
            "difficulty": ep.difficulty,
            "geodesic_distance": ep.geodesic_distance,
            "start_geodesic_distance": self.d0,
            "called_stop": self.stopped,
            **m._asdict(),
            "switch_step": getattr(agent, "switch_step", None),
            "switch_true_visibility": sv,
            "false_switch": None if sv is None else bool(sv < FALSE_SWITCH_VISIBILITY),
            "wrong_stop": bool(self.stopped and not m.success),
            "rejected_places": getattr(agent, "rejections", None),
            "bumped_cells": int(agent.map.bumped.sum()) if hasattr(agent, "map") else None,
            "bumps_forgotten": getattr(agent, "bumps_forgotten", None),
            "final_mode": None if mode is None else str(mode.value if hasattr(mode, "value") else mode),
            "object_error_m": _object_error(env, agent),
            **(self.track.record(env, agent) if self.track is not None else {}),
        }
        rec = finite_or_none(rec)
        if self.recorder is not None:
            self.recorder.end_episode(rec)
        return rec


def run_one(cfg: RunConfig, index: int, ep: Episode, recorder=None) -> dict:
    """Run episode ``index`` and return its record (the line written to episodes.jsonl)."""
    run = EpisodeRun(cfg, index, ep, recorder)
    while not run.done:
        run.step()
    return run.record()


def run_lockstep(cfg: RunConfig, todo, k: int, batcher=None) -> Iterator[dict]:
    """Run the episodes ``todo`` ((index, Episode), in order) K at a time in lockstep; yield their records in
    the order of ``todo`` (a finished episode's slot takes the next one at once; a record waits for those
    before it). Each episode has its own environment (``new_env``); ``batcher``: a ``batching.Batcher``."""
    from ..sim import scenes
    from .batching import Batcher

    if k < 1:
        raise ValueError(f"batch size {k} is below 1")
    todo = list(todo)
    k = max(1, min(k, len(todo)))
    scenes.keep_at_least(k + 1)  # every slot's scene stays loaded (a reload costs seconds)
    batcher = batcher or Batcher()
    pending = iter(todo)
    envs = [new_env(cfg) for _ in range(k)]
    slots: list = [None] * k
    order: list[int] = []
    done: dict[int, dict] = {}

    def fill(s: int) -> None:
        nxt = next(pending, None)
        if nxt is None:
            slots[s] = None
            return
        i, ep = nxt
        order.append(i)
        slots[s] = EpisodeRun(cfg, i, ep, env=envs[s])

    for s in range(k):
        fill(s)
    emitted = 0
    while any(r is not None for r in slots):
        active = [r for r in slots if r is not None]
        batcher.prefetch(active)
        for s, run in enumerate(slots):
            if run is None:
                continue
            run.step()
            if run.done:
                done[run.index] = run.record()
                fill(s)
        while emitted < len(order) and order[emitted] in done:
            yield done.pop(order[emitted])
            emitted += 1


_WORKER_CFG: RunConfig | None = None


def _worker_init(cfg_dict: dict) -> None:
    from ..base.workers import worker_signals

    global _WORKER_CFG
    worker_signals()  # the parent handles Ctrl-C and terminates the pool
    _WORKER_CFG = from_dict(RunConfig, cfg_dict)


def _worker_run(job):
    index, ep_dict = job
    return run_one(_WORKER_CFG, index, Episode.from_habitat(ep_dict))


def _worker_run_lockstep(job):
    k, eps = job
    return list(run_lockstep(_WORKER_CFG, [(i, Episode.from_habitat(d)) for i, d in eps], k))


LOCKSTEP_CHUNK = 4
"""--batch-episodes K with several workers: each worker task is 4 K consecutive episodes in lockstep."""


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


def _execution_order(
    episodes: list[Episode], done: set[int], chosen: set[int] | None = None
) -> list[tuple[int, Episode]]:
    """The missing episodes (of ``chosen``, if given: ``chosen_ids``), scene by scene (scenes are generated
    once per process), in a fixed order."""
    first: dict[str, int] = {}
    for i, e in enumerate(episodes):
        first.setdefault(e.scene_id, i)
    todo = [(i, e) for i, e in enumerate(episodes) if i not in done and (chosen is None or i in chosen)]
    return sorted(todo, key=lambda ie: (first[ie[1].scene_id], ie[0]))


def run_episodes(
    cfg: RunConfig,
    out_dir: Path,
    workers: int = 1,
    resume: bool = False,
    recorder_factory=None,
    show_progress: bool = True,
    ray_address: str | None = None,
    batch_episodes: int = 1,
) -> dict:
    """Run ``cfg`` into ``out_dir`` and return the summary (see the module docstring). ``recorder_factory``
    (called once the directory is checked and locked) makes the rerun recorder, if any. Ctrl-C and SIGTERM
    (``Terminated``) write the summary of the finished episodes and are re-raised. ``ray_address`` runs the
    episodes as Ray tasks (``workers.RayPool``; ``local``: a Ray instance of ``workers`` CPUs here), their
    lines written here, in order, by this process alone. ``batch_episodes`` K > 1 steps K episodes in lockstep
    through batched networks (``ans_debit.runs.batching``; per worker with ``workers`` > 1): the same records."""
    if workers < 1:
        raise UserError(f"--workers must be at least 1, not {workers}")
    if batch_episodes < 1:
        raise UserError(f"--batch-episodes must be at least 1, not {batch_episodes}")
    if recorder_factory is not None and (workers > 1 or ray_address):
        raise UserError("a rerun recording (--rrd/--spawn) is made by one process; use --workers 1 with it")
    if recorder_factory is not None and batch_episodes > 1:
        raise UserError(
            "a rerun recording (--rrd/--spawn) follows one episode at a time; use --batch-episodes 1 with it"
        )
    if ray_address:
        from ..base.workers import connect_ray

        connect_ray(ray_address, workers)  # not installed, unreachable: one line, before anything is written
    cfg, episodes = resolve(cfg, show_progress)
    out_dir = Path(out_dir)
    if not resume and not _is_empty(out_dir):
        raise UserError(
            f"run directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    make_dir(out_dir, "run directory")
    with RunLock(out_dir):
        records = _prepare(out_dir, cfg, episodes, resume)
        recorder = recorder_factory() if recorder_factory is not None else None
        try:
            interrupted = _run_missing(
                cfg, out_dir, episodes, records, workers, recorder, show_progress, ray_address, batch_episodes
            )
        finally:
            if recorder is not None:
                recorder.close()
        with uninterrupted():  # a signal now is raised once the summary is written
            summary = write_summary(out_dir, records, cfg) if records else {"episodes": 0}
    if interrupted is not None:
        raise interrupted
    return summary


def make_dir(path: Path, what: str) -> None:
    """Create a run's or sweep's directory: a one-line error where it cannot be written."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to {what} '{path}': {e.strerror}") from None


def append_record(f, jsonl: Path, rec: dict) -> None:
    """One episode's line appended to ``jsonl`` (open as ``f``) and flushed at once; a write that fails is a
    one-line error that keeps the lines already there."""
    try:
        f.write(dumps(rec) + "\n")
        f.flush()
    except OSError as e:
        raise UserError(
            f"cannot write '{jsonl}': {e.strerror}; the finished episodes are kept, continue with --resume"
        ) from None


def describe_job(job) -> str:
    """A run's or sweep's worker job in words, for the watchdog's errors: its episode(s) by index, id and
    scene. Jobs are (index, episode dict, ...) or, in lockstep, (K, [(index, episode dict), ...])."""

    def one(i, d):
        return f"episode {i} (id '{d.get('episode_id')}', scene '{d.get('scene_id')}')"

    if isinstance(job[1], list):
        eps = job[1]
        return one(*eps[0]) if len(eps) == 1 else f"episodes {', '.join(str(i) for i, _ in eps)} (in lockstep)"
    return one(job[0], job[1])


def make_pool(workers: int, ray_address: str | None, cfg: RunConfig):
    """The executor of a run's episodes: worker processes here, or Ray tasks (``ray_address``)."""
    from ..base.workers import OrderedPool, RayPool

    if ray_address:
        return RayPool(ray_address, workers, initializer=_worker_init, initargs=(to_dict(cfg),))
    return OrderedPool(workers, initializer=_worker_init, initargs=(to_dict(cfg),), describe=describe_job)


def lost_worker(e: WorkerError, done: int, total: int, where: Path) -> WorkerError:
    """The one-line error of a run that lost a worker: what happened, what is kept, how to go on."""
    return WorkerError(
        f"{e}; {done} of {total} episodes are finished and kept in '{where}': continue with the same command "
        f"and --resume (with --workers 1 if it happens again)"
    )


def _results(cfg, todo, workers, recorder, ray_address, batch_episodes):
    """The records of the episodes ``todo``, in its order, and the pool that makes them (or None)."""
    if not ray_address and (workers == 1 or len(todo) <= 1):
        if batch_episodes > 1:
            return run_lockstep(cfg, todo, batch_episodes), None
        return (run_one(cfg, i, e, recorder) for i, e in todo), None
    pool = make_pool(workers, ray_address, cfg)
    if batch_episodes == 1:
        return pool.imap(_worker_run, [(i, e.to_habitat()) for i, e in todo]), pool
    n = LOCKSTEP_CHUNK * batch_episodes
    chunks = [todo[j : j + n] for j in range(0, len(todo), n)]
    jobs = [(batch_episodes, [(i, e.to_habitat()) for i, e in c]) for c in chunks]
    return (rec for recs in pool.imap(_worker_run_lockstep, jobs) for rec in recs), pool


def _run_missing(cfg, out_dir, episodes, records, workers, recorder, show_progress, ray_address=None, batch_episodes=1):
    """Run the episodes not in ``records`` (appending to them and to episodes.jsonl); returns the
    interruption (KeyboardInterrupt / Terminated) or the lost worker (``WorkerError``) that stopped the run,
    else None."""
    from ..sim.meshio import SceneLoadError

    jsonl = out_dir / "episodes.jsonl"
    chosen = chosen_ids(cfg.episodes.ids, episodes)
    todo = _execution_order(episodes, {r["index"] for r in records}, chosen)
    total = len(episodes) if chosen is None else len(chosen)
    bar = tqdm(total=total, initial=len(records), desc="episodes", unit="ep", disable=None if show_progress else True)
    pool = None
    try:
        with bar, open(jsonl, "a") as f:
            results, pool = _results(cfg, todo, workers, recorder, ray_address, batch_episodes)
            for rec in results:
                append_record(f, jsonl, rec)
                records.append(rec)
                bar.update(1)
                bar.set_postfix(SR=f"{sum(r['success'] for r in records) / len(records):.2f}")
                raise_if_stop_requested()
    except (KeyboardInterrupt, Terminated) as e:
        return e
    except WorkerError as e:  # the summary of the finished episodes is written, then this is raised
        return lost_worker(e, len(records), total, out_dir)
    except SceneLoadError as e:
        raise UserError(str(e)) from None
    finally:
        if pool is not None:
            pool.close()
    return None
