"""Threshold-sensitivity sweeps (``ans-debit sweep``): one run directory per T under the sweep folder, and
sweep.csv / sweep.json / sweep.md / sweep.png over them."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

from .config import ADDED_KEYS, RunConfig
from .configtools import first_difference, to_dict
from .errors import UserError
from .evaluation import _num
from .rundir import RunLock, atomic_write_text, dumps
from .runner import _is_empty, resolve, run_episodes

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
