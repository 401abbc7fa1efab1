"""``ans-debit eval scaling``: how held-out quality grows with compute, per training recipe.

A recipe's curve is the snapshots of one ``train rpev`` run (``--snapshot-every``), each scored on a fixed
pair set (``pairs make``) with ``eval rpev``'s metrics, against the training seconds and the training pairs
the run had spent when the snapshot was taken. The run's learning rate follows its own schedule to its last
step, so a snapshot before the end is a point of that run, not of a run that stops there (a run of that
length decays earlier, so it usually scores at or above the snapshot): the curves compare recipes fairly
at the final budget and conservatively before it.

A run started from another model (``--init``: the run it came from, or a shipped checkpoint's card)
continues that model's curve: ``train_seconds_total`` and ``pairs_seen_total`` add what was spent before.

Scores are kept in ``RUN/snapshots/scores.jsonl`` (one line per snapshot and pair set, appended and flushed),
so a curve grows as its run goes on and a rerun scores only the new snapshots.

Trend: each error (1 - F1 and 1 - precision of the switch at T = 0.5, vis MAE, 100 - the 2 m & 20 deg
accuracy) is fitted as a power law of the training seconds, err = c * s^-alpha (least squares on the logs
of the snapshots from the second on: the first, in the warm-up, is not on the trend), the usual form of
scaling laws; ``predict`` extrapolates it to 8 and 24 hours. With a handful of points over less than two
decades the extrapolation is a guide to which recipe to run long, not a promise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

METRICS = ("switch_f1_0.5", "switch_p_0.5", "switch_r_0.5", "vis_mae", "vis_acc", "pose_acc_2m20deg")
"""What a curve holds per snapshot (besides the negatives' false-positive rate)."""
FITTED = {
    "switch_f1_0.5": lambda y: 1.0 - y,
    "switch_p_0.5": lambda y: 1.0 - y,
    "vis_mae": lambda y: y,
    "pose_acc_2m20deg": lambda y: 100.0 - y,
}
"""Metric -> its error (what the power law fits); the metric is the error mapped back."""
UNFIT = {
    "switch_f1_0.5": lambda e: 1.0 - e,
    "switch_p_0.5": lambda e: 1.0 - e,
    "vis_mae": lambda e: e,
    "pose_acc_2m20deg": lambda e: 100.0 - e,
}
HOURS = (8, 24)


def thin(snaps: list[Path], n: int | None) -> list[Path]:
    """At most ``n`` of a run's snapshots, spread evenly in log steps, the last always kept (None: all)."""
    if n is None or len(snaps) <= n:
        return snaps
    if n == 1:
        return snaps[-1:]
    steps = np.log([max(int(json.loads(p.with_suffix(".json").read_text()).get("steps") or 1), 1) for p in snaps])
    want = np.linspace(steps[0], steps[-1], n)
    keep = sorted({int(np.argmin(np.abs(steps - w))) for w in want} | {len(snaps) - 1})
    return [snaps[k] for k in keep]


def snapshots(run: Path) -> list[Path]:
    """A run's snapshots in step order, and its final model if it finished."""
    snaps = sorted((run / "snapshots").glob("step-*.safetensors"))
    final = run / "model.safetensors"
    if final.is_file():
        steps = json.loads(final.with_suffix(".json").read_text()).get("steps")
        if not snaps or json.loads(snaps[-1].with_suffix(".json").read_text()).get("steps") != steps:
            snaps.append(final)
    return snaps


def spent_before(run: Path) -> tuple[float, int]:
    """(training seconds, pairs) spent on the model a run started from (``--init``): the stages on a shipped
    checkpoint's card, or the run it came from and the ones before that; (0, 0) from scratch."""
    from perception.checkpoints import CheckpointError, resolve

    from .lineage import _sidecar

    try:
        init = json.loads((run / "config.json").read_text()).get("train", {}).get("init")
    except (OSError, ValueError):
        return 0.0, 0
    if not init:
        return 0.0, 0
    try:
        path = resolve(init)
    except CheckpointError:
        return 0.0, 0
    side = _sidecar(path)
    card = side.get("card") or {}
    if "total_train_seconds" in card:
        return float(card["total_train_seconds"]), int(card.get("total_pairs_seen", 0))
    home = path.parent.parent if path.parent.name == "snapshots" else path.parent  # a run's model or snapshot
    s, p = spent_before(home) if (home / "config.json").is_file() else (0.0, 0)
    return s + float(side.get("train_seconds") or 0.0), p + int(side.get("pairs_seen") or 0)


def summary(res: dict, negatives: dict | None) -> dict:
    """The curve's figures of one ``perception.rpev_metrics.evaluate`` result."""
    sw = res["switch"]["0.5"]
    p, r = sw["precision"], sw["recall"]
    f1 = None if not p or not r else 2 * p * r / (p + r)
    out = {
        "switch_f1_0.5": f1,
        "switch_p_0.5": p,
        "switch_r_0.5": r,
        "vis_mae": res["vis_mae"],
        "vis_acc": res["vis_acc"],
        "pose_acc_2m20deg": res["pose_acc_2m20deg"],
        "pose_acc_1m10deg": res["pose_acc_1m10deg"],
    }
    if negatives is not None:
        out["negatives_fp_0.5"] = negatives["false_positive_rate"]["0.5"]
    return out


def score_run(run: Path, pairs_dir: Path, tau: float = 0.1, progress=None, points: int | None = None) -> list[dict]:
    """Every snapshot of ``run`` (or ``points`` of them, ``thin``) scored on the pair set (cached in
    ``scores.jsonl``), in step order."""
    from perception.rpev_metrics import evaluate, negative_scores

    from ..base.rundir import file_sha
    from .pairs import PART_NAMES, read_negatives, read_pair_set
    from .predictors import predict_checkpoint

    ps, meta = read_pair_set(pairs_dir)
    negs = read_negatives(pairs_dir)
    cache = run / "snapshots" / "scores.jsonl"
    done: dict[tuple[str, str], dict] = {}
    if cache.is_file():
        for line in cache.read_text().splitlines():
            try:
                row = json.loads(line)
                done[(row["sha256"], row["pairs_sha256"])] = row
            except (ValueError, KeyError):
                continue  # a line cut short by a stopped scorer is scored again
    rows = []
    s0, p0 = spent_before(run)
    for snap in thin(snapshots(run), points):
        card = json.loads(snap.with_suffix(".json").read_text())
        key = (file_sha(snap), meta["sha256"])
        if key not in done:
            pred = predict_checkpoint(ps, snap)
            res = evaluate(pred, {"t": ps.t, "R": ps.R, "v": ps.v}, ps.part, PART_NAMES, tau=tau)
            neg = negative_scores(predict_checkpoint(negs, snap)["v"]) if negs is not None else None
            row = {
                "snapshot": snap.name,
                "sha256": key[0],
                "pairs_sha256": key[1],
                "step": card.get("steps"),
                "pairs_seen": card.get("pairs_seen"),
                "train_seconds": card.get("train_seconds"),
                **summary(res, neg),
            }
            cache.parent.mkdir(exist_ok=True)
            with open(cache, "a") as fh:
                fh.write(json.dumps(row) + "\n")
                fh.flush()
            done[key] = row
        rows.append(
            {
                **done[key],
                "train_seconds_total": done[key]["train_seconds"] + s0,
                "pairs_seen_total": done[key]["pairs_seen"] + p0,
            }
        )
        if progress:
            progress(1)
    return rows


def fit_power_law(seconds, errors) -> tuple[float, float] | None:
    """(c, alpha) of err = c * s^-alpha by least squares on logs; None with fewer than 2 usable points."""
    s, e = np.asarray(seconds, float), np.asarray(errors, float)
    ok = np.isfinite(s) & np.isfinite(e) & (s > 0) & (e > 0)
    if ok.sum() < 2:
        return None
    slope, icpt = np.polyfit(np.log(s[ok]), np.log(e[ok]), 1)
    return float(math.exp(icpt)), float(-slope)


def trends(rows: list[dict]) -> dict:
    """Per fitted metric: the power law over the snapshots from the second on, and its 8 h / 24 h values."""
    use = rows[1:] if len(rows) > 2 else rows
    out = {}
    for m, err in FITTED.items():
        pts = [
            (r.get("train_seconds_total", r["train_seconds"]), err(r[m]))
            for r in use
            if r.get(m) is not None and r.get("train_seconds")
        ]
        fit = fit_power_law([p[0] for p in pts], [p[1] for p in pts])
        if fit is None:
            out[m] = None
            continue
        c, alpha = fit
        out[m] = {
            "c": c,
            "alpha": alpha,
            **{f"at_{h}h": UNFIT[m](c * (h * 3600.0) ** -alpha) for h in HOURS},
        }
    return out


def scaling_figure(out: Path, curves: dict[str, list[dict]], fits: dict[str, dict]) -> None:
    """Per metric, every recipe's snapshots against training seconds (top row, with the fitted trend to 24 h)
    and against training pairs seen (bottom row)."""
    from viz.figures import plt, save_png

    names = list(FITTED)
    titles = {
        "switch_f1_0.5": "switch F1 at T = 0.5",
        "switch_p_0.5": "switch precision at T = 0.5",
        "vis_mae": "vis MAE (lower is better)",
        "pose_acc_2m20deg": "2 m & 20 deg (%)",
    }
    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 7.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, rows) in enumerate(curves.items()):
        col = colors[k % len(colors)]
        for j, m in enumerate(names):
            pts = [(r["train_seconds_total"], r["pairs_seen_total"], r[m]) for r in rows if r.get(m) is not None]
            if not pts:
                continue
            s, p, y = (np.array(v, float) for v in zip(*pts))
            axes[0, j].plot(s / 60.0, y, "o-", color=col, label=label)
            axes[1, j].plot(p, y, "o-", color=col, label=label)
            f = (fits.get(label) or {}).get(m)
            if f:
                xs = np.geomspace(s.min(), 24 * 3600.0, 50)
                axes[0, j].plot(xs / 60.0, UNFIT[m](f["c"] * xs ** -f["alpha"]), "--", color=col, alpha=0.6)
    for j, m in enumerate(names):
        for i in (0, 1):
            axes[i, j].set_xscale("log")
            axes[i, j].set_title(titles[m], fontsize=10)
            axes[i, j].grid(alpha=0.3, which="both")
        for h in HOURS:
            axes[0, j].axvline(h * 60, color="0.6", lw=0.8, ls=":")
        axes[0, j].set_xlabel("training minutes (one core; dotted: 8 h, 24 h)")
        axes[1, j].set_xlabel("training pairs seen")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("DEBiT encoder recipes: held-out val pairs against compute (dashed: fitted power law of the error)")
    fig.tight_layout()
    save_png(fig, out)
