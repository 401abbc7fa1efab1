"""The tables of a threshold sweep (``ans_debit.runs.sweep``): a row per T (per value and T) from the runs'
summaries, and sweep.csv / sweep.md / sweep.png with how the sweep ran."""

from __future__ import annotations

import json
from pathlib import Path

from ..base.rundir import atomic_write_text
from .config import RunConfig
from .evaluation import _num


def threshold_name(t: float) -> str:
    """The sub-run directory of threshold t: ``T_0.50`` (two decimals where they are exact, up to six
    otherwise: ``T_0.501``), so distinct thresholds never share a directory."""
    s = f"{t:.2f}"
    if float(s) != round(t, 6):
        s = f"{t:.6f}".rstrip("0")
    return f"T_{s}"


def _value_text(v) -> str:
    if v is None or isinstance(v, bool):
        return json.dumps(v)
    return repr(v) if isinstance(v, float) else str(v)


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


def _write_tables(out_dir: Path, cfg: RunConfig, rows: list[dict], how: str, vary_key: str | None = None) -> None:
    """sweep.csv, sweep.md (``how``: how it ran) and sweep.png of one threshold sweep (``rows``: ``_sweep_row``
    by T), or of a sweep of ``vary_key`` beside T (its value the first column, a colour per value)."""
    from viz.figures import sweep_plot

    def cell(r, c):
        v = r[c]
        return _value_text(v) if c == vary_key and (v is None or isinstance(v, bool)) else _csv_cell(v)

    cols = ([vary_key] if vary_key is not None else []) + SWEEP_COLUMNS
    csv = ",".join(cols) + "\n" + "".join(",".join(cell(r, c) for c in cols) + "\n" for r in rows)
    atomic_write_text(out_dir / "sweep.csv", csv)
    atomic_write_text(out_dir / "sweep.md", sweep_markdown(cfg, rows, how, vary_key=vary_key))
    sweep_plot(out_dir / "sweep.png", rows, series=vary_key)


def sweep_markdown(cfg: RunConfig, rows: list[dict], how: str, vary_key: str | None = None) -> str:
    """sweep.md: the settings, ``how`` the sweep ran, and a row per T (per value of ``vary_key`` and T)."""
    a, e = cfg.agent, cfg.episodes
    title = "# Threshold sweep" if vary_key is None else f"# Sweep of {vary_key} beside the threshold T"
    head = "| T | SR | SPL | soft-SPL | DTG (m) | mean switch step | false-switch rate |"
    rule = "|---|---|---|---|---|---|---|"
    if vary_key is not None:
        head, rule = f"| {vary_key} " + head, "|---" + rule
    md = [
        title,
        "",
        f"agent {a.kind}, mapper {a.mapper}, pose {a.pose}, perception {a.perception} (oracle noise "
        f"{a.oracle.noise}), {e.task} {e.file or 'split ' + str(e.split)}, {rows[0]['episodes']} episodes per T",
        "",
        how,
        "",
        head,
        rule,
    ]
    for r in rows:
        lead = "" if vary_key is None else f"| {_value_text(r[vary_key])} "

        def ci(k, lo, hi, fmt, r=r):
            return f"{_num(r[k], fmt)} [{_num(r[lo], fmt)}, {_num(r[hi], fmt)}]"

        md.append(
            f"{lead}| {threshold_name(r['threshold'])[2:]} | {ci('success_rate', 'sr_lo', 'sr_hi', '.3f')} | "
            f"{ci('spl', 'spl_lo', 'spl_hi', '.3f')} | {ci('soft_spl', 'soft_spl_lo', 'soft_spl_hi', '.3f')} | "
            f"{ci('dtg', 'dtg_lo', 'dtg_hi', '.2f')} | {_num(r['mean_switch_step'], '.1f')} | "
            f"{_num(r['false_switch_rate'], '.3f')} |"
        )
    return "\n".join(md) + "\n"


def _how_it_ran_varied(key: str, why: str | None, stats, sub_stats: dict | None) -> str:
    if why is not None:
        inner = ""
        if sub_stats and sub_stats.get("why") is None and sub_stats.get("forked"):
            inner = " (each value's thresholds forked where T decides)"
        elif sub_stats and sub_stats.get("why"):
            inner = f" (each value's thresholds one after another: {sub_stats['why']})"
        return f"Each value of {key} ran on its own, one after another ({why}){inner}."
    st, runs = stats
    if not runs:
        return f"Episodes forked across the values of {key} and the thresholds (nothing was left to run in this call)."
    reads = st.first_reads
    at_start = sum(1 for r in reads if r == 0)
    later = [r for r in reads if r > 0]
    parts = [f"{at_start} at the start"] if at_start else []
    if later:
        parts.append(f"{len(later)} later (mean step {sum(later) / len(later):.1f})")
    read_txt = ", ".join(parts) if parts else "none"
    restarted = (
        f"; {st.restarted} values run again from the start, their setting held where a copy cannot swap it"
        if st.restarted
        else ""
    )
    return (
        f"Episodes forked across the values of {key} where it is read, and across the thresholds where T decides "
        f"(exact: the same lines as independent runs); this call ran {runs} episodes in {st.executed} steps for the "
        f"{st.total} of independent runs ({st.shared_share:.1%} shared; {st.forks} threshold forks, "
        f"{st.value_forks} value forks: reads of {key} that parted values {read_txt}; {st.never_read} branches "
        f"never read it; {st.replayed} steps replayed{restarted})."
    )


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
