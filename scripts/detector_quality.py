#!/usr/bin/env python
"""SR against detector quality: the oracle perception replays a measured detector's errors (a noise
profile, ``ans-debit eval rpev --profile-out``) scaled from 0 (the oracle) to 2 (twice the errors), for each
switch rule, on the same episodes.

    python scripts/detector_quality.py --profile PROFILE.json --episodes 28 --out DIR \
        [--scales 0,0.5,1,1.5,2] [--rules first,evidence] [--mapper gt --pose gt] [--set KEY=VALUE ...]

One ``ans-debit run`` per (rule, scale) under DIR/<rule>-s<scale> (``--resume``: an interrupted curve
continues), then DIR/curve.json (the rows), DIR/curve.md (the table) and DIR/curve.png (SR with its 95%
Wilson interval and the wrong-STOP rate against the scale, a line per rule).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path


def run_dir(out: Path, rule: str, scale: float) -> Path:
    return out / f"{rule}-s{scale:g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", required=True)
    ap.add_argument("--episodes", type=int, default=28)
    ap.add_argument("--scales", default="0,0.5,1,1.5,2")
    ap.add_argument("--rules", default="first,evidence")
    ap.add_argument("--mapper", default="gt")
    ap.add_argument("--pose", default="gt")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed to every run")
    ap.add_argument("--label", default=None, help="the arm's name in the table and plot (default: the rule)")
    ap.add_argument("--also", action="append", default=[], metavar="CURVE.json", help="add another curve's rows")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        scales = [float(s) for s in args.scales.split(",") if s.strip()]
    except ValueError:
        print(f"error: --scales '{args.scales}' is not a comma-separated list of numbers", file=sys.stderr)
        return 2
    rules = [r.strip() for r in args.rules.split(",") if r.strip()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    exe = str(Path(sys.executable).with_name("ans-debit"))
    rows = []
    for rule in rules:
        for s in scales:
            d = run_dir(out, rule, s)
            cmd = [exe, "run", "--episodes", str(args.episodes), "--mapper", args.mapper, "--pose", args.pose]
            cmd += ["--perception", "oracle", "--workers", str(args.workers), "--out", str(d), "--json"]
            cmd += ["--set", f"agent.oracle.profile={args.profile}", "--set", f"agent.oracle.profile_scale={s:g}"]
            cmd += ["--set", f"agent.switch.rule={rule}"]
            if args.max_steps:
                cmd += ["--max-steps", str(args.max_steps)]
            for kv in args.set:
                cmd += ["--set", kv]
            if d.exists():
                cmd.append("--resume")
            print(f"{rule} x{s:g} -> {d}", flush=True)
            done = subprocess.run(cmd, stdout=subprocess.DEVNULL)
            if done.returncode != 0:
                print(
                    f"error: the run of {rule} at scale {s:g} failed (exit {done.returncode}); see {d}", file=sys.stderr
                )
                return done.returncode
            sm = json.loads((d / "summary.json").read_text())
            rows.append(
                {
                    "rule": args.label or rule,
                    "scale": s,
                    "episodes": sm["episodes"],
                    "success_rate": sm["success_rate"],
                    "sr_ci95": sm["success_rate_ci95"],
                    "spl": sm["spl"],
                    "soft_spl": sm.get("soft_spl"),
                    "distance_to_goal": sm.get("distance_to_goal"),
                    "false_switch_rate": sm.get("false_switch_rate"),
                    "wrong_stop_rate": sm.get("wrong_stop_rate"),
                }
            )
    meta = {"profile": args.profile, "mapper": args.mapper, "pose": args.pose, "sets": args.set, "rows": rows}
    tmp = out / "curve.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(out / "curve.json")
    for other in args.also:  # the table and the plot show them too; curve.json keeps this curve's rows
        try:
            rows = json.loads(Path(other).read_text())["rows"] + rows
        except (OSError, ValueError, KeyError) as e:
            print(f"error: --also '{other}' is not a curve.json of this script ({e})", file=sys.stderr)
            return 2
    lines = [
        "| arm | scale | episodes | SR [95% CI] | SPL | soft-SPL | DTG (m) | false-switch rate | wrong-STOP rate |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def f(x, fmt=".3f"):
        return "-" if x is None else format(x, fmt)

    for r in rows:
        lo, hi = r["sr_ci95"]
        lines.append(
            f"| {r['rule']} | {r['scale']:g} | {r['episodes']} | {r['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] | "
            f"{f(r['spl'])} | {f(r['soft_spl'])} | {f(r['distance_to_goal'], '.2f')} | {f(r['false_switch_rate'])} | "
            f"{f(r['wrong_stop_rate'])} |"
        )
    (out / "curve.md").write_text("\n".join(lines) + "\n")
    plot(out / "curve.png", rows, args)
    print("\n".join(lines))
    return 0


def plot(path: Path, rows: list[dict], args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for k, rule in enumerate(dict.fromkeys(r["rule"] for r in rows)):
        rs = [r for r in rows if r["rule"] == rule]
        x = [r["scale"] for r in rs]
        c = f"C{k}"
        ax.plot(x, [r["success_rate"] for r in rs], "o-", color=c, label=f"SR, {rule}")
        ax.fill_between(x, [r["sr_ci95"][0] for r in rs], [r["sr_ci95"][1] for r in rs], color=c, alpha=0.15)
        ws = [float("nan") if r["wrong_stop_rate"] is None else r["wrong_stop_rate"] for r in rs]
        ax.plot(x, ws, "s--", color=c, alpha=0.7, label=f"wrong-STOP rate, {rule}")
    ax.set_xlabel("detector errors (x the measured profile; 0 = oracle)")
    ax.set_ylabel("rate (SR: 95% interval shaded)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(
        f"SR against detector quality ({rows[0]['episodes']} val episodes, {args.mapper} map / {args.pose} pose)"
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
