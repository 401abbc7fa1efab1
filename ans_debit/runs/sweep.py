"""Threshold-sensitivity sweeps (``ans-debit sweep``): one run directory per T under the sweep folder, and
sweep.csv / sweep.json / sweep.md / sweep.png over them.

Each episode runs once for all the thresholds up to each step where the switch's decision depends on T,
and is forked there (``ans_debit.runs.forking``): every T's directory gets the lines, summary and all that an
independent ``ans-debit run`` with that T writes, byte for byte, for a share of the compute. Settings that
cannot fork exactly (``forking.fork_problem``: the evidence rule, a recording) and ``--independent`` run
one threshold after another, as independent runs; ``sweep.md`` says which way a sweep ran and why."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..base.configtools import first_difference, to_dict
from ..base.errors import UserError
from ..base.rundir import RunLock, atomic_write_text, dumps
from .config import ADDED_KEYS, RunConfig
from .runner import _execution_order, _is_empty, _prepare, chosen_ids, make_dir, resolve, run_episodes
from .sweep_tables import _how_it_ran, _how_it_ran_varied, _sweep_row, _value_text, _write_tables, threshold_name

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


def parse_vary(spec: str, cfg: RunConfig | None = None) -> tuple[str, list]:
    """``KEY=V1,V2,...`` (``--vary``): a config key swept beside T and its values, typed as ``--set`` types
    them; at least one value, none twice."""
    from ..base.configtools import ConfigError, apply_override, get_value

    cfg = RunConfig() if cfg is None else cfg
    if "=" not in spec:
        raise UserError(f"--vary takes KEY=V1,V2,... (e.g. agent.switch.stop_distance_m=0.25,0.5), not '{spec}'")
    key, _, text = spec.partition("=")
    key = key.strip()
    if key == "agent.switch.threshold":
        raise UserError("--vary agent.switch.threshold: T is swept by --thresholds; vary another key beside it")
    items = [x.strip() for x in text.split(",")]
    if not text.strip() or any(not x for x in items):
        raise UserError(f"--vary '{spec}': give the values as V1,V2,... with none empty")
    values = []
    for x in items:
        try:
            values.append(get_value(apply_override(cfg, f"{key}={x}"), key))
        except ConfigError as e:
            raise UserError(f"--vary: {e}") from None
    names: dict[str, str] = {}
    for x, v in zip(items, values):
        n = variant_name(key, v)
        if n in names:
            raise UserError(f"--vary '{spec}': '{names[n]}' and '{x}' are the same value of {key}")
        names[n] = x
    return key, values


def variant_name(key: str, value) -> str:
    """The folder of one value of the swept key: ``agent.switch.stop_distance_m=0.25`` (``T_<t>`` folders
    inside)."""
    text = _value_text(value)
    if any(c in text for c in '/\\:*?"<>|\0') or text in (".", "..") or len(text) > 100:
        raise UserError(
            f"--vary {key}: the value '{text}' cannot name a folder; choose values without / \\ : * ? \" < > |"
        )
    return f"{key}={text}"


def run_sweep(
    cfg: RunConfig,
    thresholds: list[float],
    out_dir: Path,
    workers: int = 1,
    resume: bool = False,
    show_progress: bool = True,
    recorder_factory=None,
    independent: bool = False,
    stats_out: dict | None = None,
    ray_address: str | None = None,
    vary: tuple[str, list] | None = None,
) -> list[dict]:
    """One run per threshold under ``out_dir/T_<t>`` (``threshold_name``); then sweep.csv, sweep.md and
    sweep.png. ``sweep.json`` records the base config and the thresholds; ``--resume`` refuses others.
    ``recorder_factory(t, name)``, if given, makes each threshold's rerun recorder (``name`` = T_<t>).
    Episodes fork across the thresholds (module docstring) unless ``independent`` or the settings cannot
    fork exactly; the results are the same either way. ``stats_out``, if given, gets how it ran: ``forked``,
    ``why`` (not forked), and the step counts of this call (``episodes_run``, ``executed_steps``,
    ``independent_steps``, ``forks``, ``replayed_steps``). ``ray_address`` runs the episodes (a forked
    sweep: each episode with all its branches) as Ray tasks (``runner.run_episodes``). ``vary`` (key, values):
    a setting swept beside T, one folder per value (``variant_name``) holding its thresholds' run directories
    (``_run_varied_sweep``)."""
    from .forking import fork_problem, with_threshold

    if vary is not None:
        return _run_varied_sweep(
            cfg, thresholds, Path(out_dir), vary, workers, resume, show_progress, recorder_factory, independent,
            stats_out, ray_address,
        )  # fmt: skip
    out_dir = Path(out_dir)
    _check_sweep_dir(out_dir, resume, workers, ray_address)
    base, episodes = resolve(cfg)
    meta = {"thresholds": thresholds, "config": to_dict(base)}
    make_dir(out_dir, "sweep directory")
    why = "--independent" if independent else fork_problem(base, recording=recorder_factory is not None)
    if len(thresholds) == 1 and why is None:
        why = "one threshold"
    with RunLock(out_dir):
        _check_meta(out_dir, meta)
        if why is None:
            if show_progress:
                print(f"{len(thresholds)} thresholds, forking each episode where T decides -> {out_dir}")
            summaries, stats = _run_forked_sweep(
                base, episodes, thresholds, out_dir, workers, show_progress, ray_address
            )
        else:
            if show_progress:
                print(f"{len(thresholds)} thresholds, one after another ({why}) -> {out_dir}")
            summaries, stats = [], None
            for t in thresholds:
                sub = out_dir / threshold_name(t)
                if show_progress:
                    print(f"threshold {t:g} -> {sub}")
                tcfg = with_threshold(cfg, t)
                factory = None if recorder_factory is None else (lambda t=t: recorder_factory(t, threshold_name(t)))
                s = run_episodes(
                    tcfg,
                    sub,
                    workers=workers,
                    resume=resume or sub.exists(),
                    recorder_factory=factory,
                    show_progress=show_progress,
                    ray_address=ray_address,
                )
                summaries.append(s)
        if stats_out is not None:
            stats_out.update(forked=why is None, why=why)
            if stats is not None:
                st, runs = stats
                stats_out.update(
                    episodes_run=runs,
                    executed_steps=st.executed,
                    independent_steps=st.total,
                    forks=st.forks,
                    replayed_steps=st.replayed,
                )
        rows = [_sweep_row(t, s) for t, s in zip(thresholds, summaries)]
        _write_tables(out_dir, base, rows, _how_it_ran(why, stats))
    return rows


def _check_sweep_dir(out_dir: Path, resume: bool, workers: int, ray_address: str | None) -> None:
    """Before anything is written: Ray reachable (one line where it is not installed or unreachable), and a
    new sweep's directory empty."""
    if ray_address:
        from ..base.workers import connect_ray

        connect_ray(ray_address, workers)
    if not resume and not _is_empty(out_dir):
        raise UserError(
            f"sweep directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )


def _vary_problem(key: str, bases: list[RunConfig], recording: bool) -> str | None:
    """Why the values of ``key`` cannot share their episodes' prefixes exactly (``forking.run_forked_grid``),
    or None: they must differ in that key alone, on the same episodes, each forking over T."""
    from ..base.configtools import get_value, with_value
    from .forking import fork_problem

    if recording:
        return "each run's rerun recording starts at the first step"
    if key.startswith("episodes."):
        return f"{key} chooses the episodes"
    for b in bases:
        p = fork_problem(b)
        if p is not None:
            return f"{key}={_value_text(get_value(b, key))}: {p}"
    for b in bases[1:]:
        if to_dict(b) != to_dict(with_value(bases[0], key, get_value(b, key))):
            return f"{key} changes other settings the runner fills in"
    return None


def _run_varied_sweep(
    cfg, thresholds, out_dir: Path, vary, workers, resume, show_progress, recorder_factory, independent,
    stats_out, ray_address,
) -> list[dict]:  # fmt: skip
    """``run_sweep`` with a setting swept beside T: ``out_dir/<key>=<value>/T_<t>/`` for every value and T, each
    value's folder a threshold sweep of its own (its sweep.csv / sweep.md / sweep.png / sweep.json), and the
    sweep's files over all of them in ``out_dir``. Where the values can share prefixes exactly
    (``_vary_problem``) each episode runs once for all values and thresholds and forks where the setting is
    read or T decides; otherwise the values run one after another, each a forked (or not) threshold sweep."""
    from ..base.configtools import with_value

    key, values = vary
    names = [variant_name(key, v) for v in values]
    if len(set(names)) != len(names):
        raise UserError(f"--vary {key}: a value is given twice")
    _check_sweep_dir(out_dir, resume, workers, ray_address)
    base, episodes = resolve(cfg)
    resolved = [resolve(with_value(cfg, key, v)) for v in values]  # each value checked before anything is written
    bases = [r[0] for r in resolved]
    meta = {"thresholds": thresholds, "vary": {"key": key, "values": values}, "config": to_dict(base)}
    make_dir(out_dir, "sweep directory")
    why_v = _why_values(key, values, base, bases, episodes, resolved, independent, recorder_factory is not None)
    with RunLock(out_dir):
        _check_meta(out_dir, meta)
        if why_v is None:
            if show_progress:
                print(f"{len(values)} values of {key} x {len(thresholds)} thresholds, forking each episode where "
                      f"{key} is read or T decides -> {out_dir}")  # fmt: skip
            summaries, stats = _run_forked_sweep(
                bases[0], episodes, thresholds, out_dir, workers, show_progress, ray_address, (key, values, names)
            )
            rows = _varied_tables(out_dir, key, values, names, bases, thresholds, summaries)
        else:
            if show_progress:
                print(f"{len(values)} values of {key}, one after another ({why_v}) -> {out_dir}")
            stats = None
            rows, sub_stats = _varied_one_by_one(
                cfg, key, values, names, thresholds, out_dir, workers, resume, show_progress, recorder_factory,
                independent, ray_address,
            )  # fmt: skip
        if stats_out is not None:
            stats_out.update(values_forked=why_v is None, values_why=why_v)
            if stats is not None:
                st, runs = stats
                stats_out.update(
                    forked=True, why=None, episodes_run=runs, executed_steps=st.executed,
                    independent_steps=st.total, forks=st.forks, replayed_steps=st.replayed,
                    value_forks=st.value_forks, first_read_steps=list(st.first_reads), never_read=st.never_read,
                    restarted=st.restarted,
                )  # fmt: skip
            else:
                stats_out.update(sub_stats)
        how = _how_it_ran_varied(key, why_v, stats, sub_stats if stats is None else None)
        _write_tables(out_dir, base, rows, how, vary_key=key)
    return rows


def _why_values(key, values, base, bases, episodes, resolved, independent, recording) -> str | None:
    """Why the values of a varied sweep run one after another (None: they fork from shared prefixes)."""
    from .forking import fork_problem

    why_t = "--independent" if independent else fork_problem(base, recording=recording)
    why_v = "--independent" if independent else _vary_problem(key, bases, recording)
    if why_v is None and any([e.episode_id for e in r[1]] != [e.episode_id for e in episodes] for r in resolved):
        why_v = f"{key} changes the episodes"
    if why_v is None and why_t is not None:
        why_v = why_t
    if why_v is None and len(values) == 1:
        why_v = "one value"
    return why_v


def _varied_tables(out_dir: Path, key: str, values, names, bases, thresholds, summaries) -> list[dict]:
    """The forked varied sweep's rows (value by value, T by T), each value's folder given its own tables."""
    rows: list[dict] = []
    k = 0
    for vi, v in enumerate(values):
        vrows = [_sweep_row(t, summaries[k + j]) for j, t in enumerate(thresholds)]
        k += len(thresholds)
        vdir = out_dir / names[vi]
        _check_meta(vdir, {"thresholds": thresholds, "config": to_dict(bases[vi])})
        _write_tables(
            vdir, bases[vi], vrows,
            f"This folder is the part with {names[vi]} of a sweep of {key} beside T ('{out_dir}/sweep.md' says "
            f"how it ran: forked across the values and the thresholds, the same lines as independent runs).",
        )  # fmt: skip
        rows.extend({key: v, **r} for r in vrows)
    return rows


def _varied_one_by_one(
    cfg, key, values, names, thresholds, out_dir: Path, workers, resume, show_progress, recorder_factory, independent,
    ray_address,
) -> tuple[list[dict], dict]:  # fmt: skip
    """The varied sweep's values one after another, each a threshold sweep of its own folder: the rows and
    the step counts summed over the values."""
    from ..base.configtools import with_value

    rows: list[dict] = []
    sub_stats: dict = {}
    for v, name in zip(values, names):
        factory = None
        if recorder_factory is not None:
            factory = lambda t, tname, name=name: recorder_factory(t, f"{name}/{tname}")  # noqa: E731
        one: dict = {}
        vrows = run_sweep(
            with_value(cfg, key, v), thresholds, out_dir / name, workers=workers,
            resume=resume or (out_dir / name).exists(), show_progress=show_progress,
            recorder_factory=factory, independent=independent, stats_out=one, ray_address=ray_address,
        )  # fmt: skip
        for k2 in ("episodes_run", "executed_steps", "independent_steps", "forks", "replayed_steps"):
            if k2 in one:
                sub_stats[k2] = sub_stats.get(k2, 0) + one[k2]
        sub_stats["forked"] = one.get("forked")
        sub_stats["why"] = one.get("why")
        rows.extend({key: v, **r} for r in vrows)
    return rows, sub_stats


def _check_meta(out_dir: Path, meta: dict) -> None:
    """(Under the sweep's lock.) Write ``sweep.json``, or check that the one there was made with ``meta``."""
    meta_path = out_dir / "sweep.json"
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"'{meta_path}' is not readable ({e}); choose another --out") from None
        added = {f"config.{k}": v for k, v in ADDED_KEYS.items()}
        keys = ("config", "thresholds", "vary")  # "vary" only in a sweep of a setting beside T
        d = first_difference({k: old.get(k) for k in keys}, {k: meta.get(k) for k in keys}, added=added)
        if d is not None:
            raise UserError(
                f"--resume: '{meta_path}' was made with other settings: {d[0]} is {json.dumps(d[1])} there, "
                f"{json.dumps(d[2])} now; rerun with the same options or choose another --out"
            )
    else:
        atomic_write_text(meta_path, dumps(meta, indent=2) + "\n")


def _fork_job(job):
    from ..sim.episodes import Episode
    from . import runner
    from .forking import run_forked_grid

    index, ep_dict, ts, key, values = job
    recs, st = run_forked_grid(runner._WORKER_CFG, ts, index, Episode.from_habitat(ep_dict), key, values)
    return index, recs, st


def _run_forked_sweep(
    base: RunConfig,
    episodes,
    thresholds,
    out_dir: Path,
    workers: int,
    show_progress: bool,
    ray_address=None,
    vary: tuple[str, list, list[str]] | None = None,
):
    """(Under the sweep's lock.) Every threshold's run directory (with ``vary`` = (key, values, folder names):
    every value's and threshold's, ``out_dir/<folder>/T_<t>``), filled by forked episodes; returns the
    summaries (threshold by threshold, value by value) and the sweep's step counts (``forking.ForkStats``
    summed, and the number of episodes run now)."""
    from contextlib import ExitStack

    from tqdm import tqdm

    from ..base.configtools import with_value
    from ..base.errors import Terminated, WorkerError, raise_if_stop_requested, uninterrupted
    from ..sim.meshio import SceneLoadError
    from .evaluation import write_summary
    from .forking import ForkStats, with_threshold
    from .runner import append_record, lost_worker

    if workers < 1:
        raise UserError(f"--workers must be at least 1, not {workers}")
    key, values, names = vary if vary is not None else (None, [None], None)
    cells = [(vi, t) for vi in range(len(values)) for t in thresholds]
    subs = {(vi, t): (out_dir / names[vi] if names else out_dir) / threshold_name(t) for vi, t in cells}
    vcfg = [base if key is None else with_value(base, key, v) for v in values]
    cfgs = {(vi, t): with_threshold(vcfg[vi], t) for vi, t in cells}
    stats = ForkStats()
    runs = 0
    interrupted = None
    with ExitStack() as stack:
        records = {}
        for c, sub in subs.items():
            make_dir(sub, "run directory")
            stack.enter_context(RunLock(sub))
            records[c] = _prepare(sub, cfgs[c], episodes, resume=True)
        done = {c: {r["index"] for r in recs} for c, recs in records.items()}
        jobs, wanted = _grid_jobs(base, episodes, cells, done, thresholds)
        bar = tqdm(
            total=wanted,
            initial=wanted - len(jobs),
            desc="episodes",
            unit="ep",
            disable=None if show_progress else True,
        )
        files = {c: stack.enter_context(open(subs[c] / "episodes.jsonl", "a")) for c in cells}
        pool = None
        try:
            with bar:
                results, pool = _grid_results(base, jobs, key, values, workers, ray_address)
                for i, vis, recs, st in results:
                    for (k, t), rec in recs.items():
                        c = (vis[k], t)
                        if i in done[c]:
                            continue  # run again only because the grid is rectangular
                        append_record(files[c], subs[c] / "episodes.jsonl", rec)
                        records[c].append(rec)
                    stats.add(st)
                    runs += 1
                    bar.update(1)
                    bar.set_postfix(shared=f"{stats.shared_share:.2f}")
                    raise_if_stop_requested()
        except (KeyboardInterrupt, Terminated) as e:
            interrupted = e
        except WorkerError as e:  # the summaries of the finished episodes are written, then this is raised
            interrupted = lost_worker(e, wanted - len(jobs) + runs, wanted, out_dir)
        except SceneLoadError as e:
            raise UserError(str(e)) from None
        finally:
            if pool is not None:
                pool.close()
        with uninterrupted():  # a signal now is raised once the summaries are written
            summaries = [write_summary(subs[c], records[c], cfgs[c]) if records[c] else {"episodes": 0} for c in cells]
    if interrupted is not None:
        raise interrupted
    return summaries, (stats, runs)


def _grid_jobs(base: RunConfig, episodes, cells, done: dict, thresholds) -> tuple[list, int]:
    """What each episode still needs, as a grid: (index, episode, thresholds, value indices) in the run's
    order, and how many episodes the sweep has in all."""
    chosen = chosen_ids(base.episodes.ids, episodes)
    order = _execution_order(episodes, set.intersection(*done.values()), chosen)
    wanted = len(episodes) if chosen is None else len(chosen)
    jobs = []
    for i, e in order:
        todo = [c for c in cells if i not in done[c]]
        jobs.append((i, e, sorted({t for _, t in todo}, key=thresholds.index), sorted({vi for vi, _ in todo})))
    return jobs, wanted


def _grid_results(base: RunConfig, jobs: list, key, values, workers: int, ray_address):
    """(index, value indices, records by (value position, T), ForkStats) of each job in order, here or from
    a pool, and the pool (None)."""
    from .forking import run_forked_grid
    from .runner import make_pool

    if not ray_address and (workers == 1 or len(jobs) <= 1):
        return (
            (i, vis, *run_forked_grid(base, ts, i, e, key, [values[v] for v in vis])) for i, e, ts, vis in jobs
        ), None
    pool = make_pool(workers, ray_address, base)
    args = [(i, e.to_habitat(), ts, key, [values[v] for v in vis]) for i, e, ts, vis in jobs]
    return ((i, vis, recs, st) for (i, recs, st), (_, _, _, vis) in zip(pool.imap(_fork_job, args), jobs)), pool
