"""Threshold-sensitivity sweeps (``ans-debit sweep``): one run directory per T under the sweep folder, and
sweep.csv / sweep.json / sweep.md / sweep.png over them.

Each episode runs once for all the thresholds up to each step where the switch's decision depends on T,
and is forked there (``ans_debit.forking``): every T's directory gets the lines, summary and all that an
independent ``ans-debit run`` with that T writes, byte for byte, for a share of the compute. Settings that
cannot fork exactly (``forking.fork_problem``: the evidence rule, a recording) and ``--independent`` run
one threshold after another, as independent runs; ``sweep.md`` says which way a sweep ran and why."""

from __future__ import annotations

import json
import math
from pathlib import Path

from .config import ADDED_KEYS, RunConfig
from .configtools import first_difference, to_dict
from .errors import UserError
from .evaluation import _num
from .rundir import RunLock, atomic_write_text, dumps
from .runner import _execution_order, _is_empty, _prepare, resolve, run_episodes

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
    independent: bool = False,
    stats_out: dict | None = None,
    ray_address: str | None = None,
) -> list[dict]:
    """One run per threshold under ``out_dir/T_<t>`` (``threshold_name``); then sweep.csv, sweep.md and
    sweep.png. ``sweep.json`` records the base config and the thresholds; ``--resume`` refuses others.
    ``recorder_factory(t, name)``, if given, makes each threshold's rerun recorder (``name`` = T_<t>).
    Episodes fork across the thresholds (module docstring) unless ``independent`` or the settings cannot
    fork exactly; the results are the same either way. ``stats_out``, if given, gets how it ran: ``forked``,
    ``why`` (not forked), and the step counts of this call (``episodes_run``, ``executed_steps``,
    ``independent_steps``, ``forks``, ``replayed_steps``). ``ray_address`` runs the episodes (a forked
    sweep: each episode with all its branches) as Ray tasks (``runner.run_episodes``)."""
    from viz.figures import sweep_plot

    from .forking import fork_problem, with_threshold

    out_dir = Path(out_dir)
    if ray_address:
        from .workers import connect_ray

        connect_ray(ray_address, workers)  # not installed, unreachable: one line, before anything is written
    if not resume and not _is_empty(out_dir):
        raise UserError(
            f"sweep directory '{out_dir}' already exists; pass --resume to continue it or choose another --out"
        )
    base, episodes = resolve(cfg)
    meta = {"thresholds": thresholds, "config": to_dict(base)}
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to sweep directory '{out_dir}': {e.strerror}") from None
    why = "--independent" if independent else fork_problem(base, recording=recorder_factory is not None)
    if len(thresholds) == 1 and why is None:
        why = "one threshold"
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
        csv = (
            ",".join(SWEEP_COLUMNS)
            + "\n"
            + "".join(",".join(_csv_cell(r[c]) for c in SWEEP_COLUMNS) + "\n" for r in rows)
        )
        atomic_write_text(out_dir / "sweep.csv", csv)
        atomic_write_text(out_dir / "sweep.md", sweep_markdown(base, rows, why, stats))
        sweep_plot(out_dir / "sweep.png", rows)
    return rows


def _fork_job(job):
    from . import runner
    from .forking import run_forked
    from .sim.episodes import Episode

    index, ep_dict, ts = job
    recs, st = run_forked(runner._WORKER_CFG, ts, index, Episode.from_habitat(ep_dict))
    return index, recs, st


def _run_forked_sweep(
    base: RunConfig, episodes, thresholds, out_dir: Path, workers: int, show_progress: bool, ray_address=None
):
    """(Under the sweep's lock.) Every threshold's run directory, filled by forked episodes; returns the
    summaries in threshold order and the sweep's step counts (``forking.ForkStats`` summed, and the number
    of episodes run now)."""
    from contextlib import ExitStack

    from tqdm import tqdm

    from .errors import Terminated, uninterrupted
    from .evaluation import write_summary
    from .forking import ForkStats, with_threshold
    from .runner import make_pool
    from .sim.meshio import SceneLoadError

    if workers < 1:
        raise UserError(f"--workers must be at least 1, not {workers}")
    subs = {t: out_dir / threshold_name(t) for t in thresholds}
    cfgs = {t: with_threshold(base, t) for t in thresholds}
    stats = ForkStats()
    runs = 0
    interrupted = None
    with ExitStack() as stack:
        records = {}
        for t, sub in subs.items():
            try:
                sub.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise UserError(f"cannot write to run directory '{sub}': {e.strerror}") from None
            stack.enter_context(RunLock(sub))
            records[t] = _prepare(sub, cfgs[t], episodes, resume=True)
        done = {t: {r["index"] for r in recs} for t, recs in records.items()}
        order = _execution_order(episodes, set.intersection(*done.values()))
        jobs = [(i, e, [t for t in thresholds if i not in done[t]]) for i, e in order]
        bar = tqdm(
            total=len(episodes),
            initial=len(episodes) - len(jobs),
            desc="episodes",
            unit="ep",
            disable=None if show_progress else True,
        )
        files = {t: stack.enter_context(open(subs[t] / "episodes.jsonl", "a")) for t in thresholds}
        pool = None
        try:
            with bar:
                if not ray_address and (workers == 1 or len(jobs) <= 1):
                    from .forking import run_forked

                    results = ((i, *run_forked(base, ts, i, e)) for i, e, ts in jobs)
                else:
                    pool = make_pool(workers, ray_address, base)
                    results = pool.imap(_fork_job, [(i, e.to_habitat(), ts) for i, e, ts in jobs])
                for _i, recs, st in results:
                    for t, rec in recs.items():
                        try:
                            files[t].write(dumps(rec) + "\n")
                            files[t].flush()
                        except OSError as e:
                            raise UserError(
                                f"cannot write '{subs[t] / 'episodes.jsonl'}': {e.strerror}; the finished episodes "
                                f"are kept, continue with --resume"
                            ) from None
                        records[t].append(rec)
                    stats.executed += st.executed
                    stats.total += st.total
                    stats.forks += st.forks
                    stats.replayed += st.replayed
                    runs += 1
                    bar.update(1)
                    bar.set_postfix(shared=f"{stats.shared_share:.2f}")
        except (KeyboardInterrupt, Terminated) as e:
            interrupted = e
        except SceneLoadError as e:
            raise UserError(str(e)) from None
        finally:
            if pool is not None:
                pool.close()
        with uninterrupted():  # a signal now is raised once the summaries are written
            summaries = [
                write_summary(subs[t], records[t], cfgs[t]) if records[t] else {"episodes": 0} for t in thresholds
            ]
    if interrupted is not None:
        raise interrupted
    return summaries, (stats, runs)


def sweep_markdown(cfg: RunConfig, rows: list[dict], independent_why: str | None = None, stats=None) -> str:
    a, e = cfg.agent, cfg.episodes
    md = [
        "# Threshold sweep",
        "",
        f"agent {a.kind}, mapper {a.mapper}, pose {a.pose}, perception {a.perception} (oracle noise "
        f"{a.oracle.noise}), {e.task} {e.file or 'split ' + str(e.split)}, {rows[0]['episodes']} episodes per T",
        "",
        _how_it_ran(independent_why, stats),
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


def _how_it_ran(why: str | None, stats) -> str:
    if why is not None:
        return f"Each threshold ran on its own, one after another ({why})."
    st, runs = stats
    if not runs:
        return "Episodes forked across the thresholds where T decides (nothing was left to run in this call)."
    return (
        f"Episodes forked across the thresholds where T decides (exact: the same lines as independent runs); "
        f"this call ran {runs} episodes in {st.executed} steps for the {st.total} of independent runs "
        f"({st.shared_share:.1%} shared; {st.forks} forks, {st.replayed} steps replayed to reach them)."
    )
