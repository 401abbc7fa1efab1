"""Matplotlib figures (PNG): the scene overview of ``ans-debit sim view``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_png(fig, out: str | Path) -> None:
    """Write a figure atomically (a temporary file, then a rename) and close it."""
    fig.tight_layout()
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp.png")
    try:
        fig.savefig(tmp)
        tmp.replace(out)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)


def scene_overview(
    out: str | Path,
    title: str,
    views: list[np.ndarray],
    view_poses: list[tuple[float, float, float]],
    navigable: np.ndarray,
    obstacle: np.ndarray,
    extent: tuple[float, float, float, float],
    rooms: list[tuple[str, tuple[float, float, float, float]]] | None = None,
    depths: list[np.ndarray] | None = None,
) -> None:
    """A figure with agent views (and their depth) and the top-down navigable grid with the view poses.

    ``extent`` = (x_min, x_max, z_max, z_min) in world metres for ``imshow`` (rows grow with +Z, drawn
    downwards); poses are world (x, z, yaw)."""
    n = len(views)
    cols = max(4, math.ceil(n / 2))
    rows_views = math.ceil(n / cols) * (2 if depths else 1)
    fig = plt.figure(figsize=(3.2 * cols, 3.2 * rows_views + 6.5), dpi=110)
    gs = fig.add_gridspec(rows_views + 2, cols)
    for i, im in enumerate(views):
        r, c = divmod(i, cols)
        rr = r * (2 if depths else 1)
        ax = fig.add_subplot(gs[rr, c])
        ax.imshow(im)
        ax.set_title(f"view {i}", fontsize=9)
        ax.axis("off")
        if depths:
            ax = fig.add_subplot(gs[rr + 1, c])
            ax.imshow(depths[i], cmap="magma")
            ax.set_title(f"depth {i} (max {depths[i].max():.1f} m)", fontsize=8)
            ax.axis("off")
    ax = fig.add_subplot(gs[rows_views:, :])
    img = np.ones(navigable.shape + (3,))
    img[obstacle] = (0.25, 0.25, 0.3)
    img[navigable] = (0.75, 0.9, 0.75)
    ax.imshow(img, extent=extent, interpolation="nearest")
    for name, (x0, z0, x1, z1) in rooms or []:
        ax.text((x0 + x1) / 2, (z0 + z1) / 2, name, ha="center", va="center", fontsize=8, color="0.3")
    for i, (x, z, yaw) in enumerate(view_poses):
        ax.plot([x], [z], "o", color="tab:red", ms=5)
        ax.arrow(x, z, -0.6 * math.sin(yaw), -0.6 * math.cos(yaw), width=0.04, color="tab:red")
        ax.text(x + 0.15, z + 0.15, str(i), color="tab:red", fontsize=9)
    ax.set_xlabel("world X (m)")
    ax.set_ylabel("world Z (m)")
    ax.set_title("navigable grid (green), obstacles (dark), view poses (red)", fontsize=10)
    fig.suptitle(title)
    save_png(fig, out)


def sweep_plot(out: str | Path, rows: list[dict], series: str | None = None) -> None:
    """SR and SPL against the visibility threshold T, with 95% intervals (a PNG). ``series``: a key of the
    rows swept beside T (``ans-debit sweep --vary``): SR (solid) and SPL (dashed) per value, one colour each."""

    def col(rs, key):  # None (a value that does not exist) plots as a gap
        return np.array([np.nan if r[key] is None else r[key] for r in rs], float)

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    if series is None:
        t = np.array([r["threshold"] for r in rows])
        for key, lo, hi, label, color in (
            ("success_rate", "sr_lo", "sr_hi", "SR", "tab:blue"),
            ("spl", "spl_lo", "spl_hi", "SPL", "tab:orange"),
        ):
            ax.plot(t, col(rows, key), "o-", color=color, label=label)
            ax.fill_between(t, col(rows, lo), col(rows, hi), color=color, alpha=0.2)
        ax.set_title(f"threshold sensitivity ({rows[0]['episodes']} episodes per T)")
    else:
        groups: dict = {}
        for r in rows:
            groups.setdefault(json.dumps(r[series]), []).append(r)
        cmap = plt.get_cmap("viridis")
        for k, (label, rs) in enumerate(groups.items()):
            color = cmap(k / max(1, len(groups) - 1) * 0.9)
            t = np.array([r["threshold"] for r in rs])
            ax.plot(t, col(rs, "success_rate"), "o-", color=color, label=f"SR, {label}")
            ax.fill_between(t, col(rs, "sr_lo"), col(rs, "sr_hi"), color=color, alpha=0.12)
            ax.plot(t, col(rs, "spl"), "s--", color=color, label=f"SPL, {label}", alpha=0.8)
        ax.set_title(f"{series} beside T ({rows[0]['episodes']} episodes each)", fontsize=9)
        ax.legend(fontsize=7, ncol=2)
    ax.set_xlabel("visibility threshold T")
    ax.set_ylabel("metric (95% interval shaded)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    if series is None:
        ax.legend()
    save_png(fig, out)


def pairs_histogram(out: str | Path, v: np.ndarray, geodesic: np.ndarray, part: np.ndarray, part_names) -> None:
    """A pair set at a glance: the distribution of v*, and of the geodesic distance per part."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110)
    axes[0].hist(v, bins=np.linspace(0, 1, 26), color="tab:blue")
    axes[0].set_xlabel("visibility v*")
    axes[0].set_ylabel("pairs")
    axes[0].set_title(f"v* ({len(v)} pairs, {np.mean(v > 0.1):.0%} above 0.1)")
    for k, name in enumerate(part_names):
        sel = part == k
        if sel.any():
            axes[1].hist(
                geodesic[sel],
                bins=np.linspace(0, max(float(geodesic.max()), 1.0), 30),
                alpha=0.6,
                label=f"{name} ({int(sel.sum())})",
            )
    axes[1].set_xlabel("geodesic distance to the goal (m)")
    axes[1].legend(fontsize=8)
    axes[1].set_title("distance per part")
    save_png(fig, out)


def rpev_figure(out: str | Path, name: str, v_pred, v_true, t_err, r_err, geodesic, pose_mask) -> None:
    """v against v*, and the pose errors (pairs with v* > tau) against the geodesic distance to the goal."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.9), dpi=110)
    axes[0].scatter(v_true, v_pred, s=8, alpha=0.5)
    axes[0].plot([0, 1], [0, 1], "k--", lw=0.8)
    axes[0].set_xlabel("v* (label)")
    axes[0].set_ylabel("v (predicted)")
    axes[0].set_title(f"{name}: visibility")
    axes[1].scatter(geodesic[pose_mask], t_err[pose_mask], s=8, alpha=0.5, color="tab:orange")
    axes[1].axhline(1.0, color="k", lw=0.8, ls="--")
    axes[1].set_xlabel("geodesic distance to the goal (m)")
    axes[1].set_ylabel("|t - t*| (m)")
    axes[1].set_title("translation error")
    axes[2].scatter(geodesic[pose_mask], r_err[pose_mask], s=8, alpha=0.5, color="tab:green")
    axes[2].axhline(10.0, color="k", lw=0.8, ls="--")
    axes[2].set_xlabel("geodesic distance to the goal (m)")
    axes[2].set_ylabel("rotation error (deg)")
    axes[2].set_title("rotation error")
    save_png(fig, out)


def training_curves(out: str | Path, log_csv: str | Path, eval_csv: str | Path, task: str) -> None:
    """The training loss (and its parts) against the step, and the held-out figures of ``eval.csv``."""
    import csv

    def rows(p):
        p = Path(p)
        if not p.exists():
            return []
        with open(p, newline="") as f:
            return list(csv.DictReader(f))

    log, ev = rows(log_csv), rows(eval_csv)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), dpi=110)
    if log:
        steps = [int(r["step"]) for r in log]
        for key in ("loss", "v", "t", "R"):
            if key in log[0] and log[0][key] != "":
                axes[0].plot(steps, [float(r[key]) for r in log], label=key)
        axes[0].set_yscale("log")
        axes[0].legend()
    axes[0].set_xlabel("step")
    axes[0].set_title(f"{task}: training loss")
    if ev:
        steps = [int(r["step"]) for r in ev]
        for key in ev[0]:
            if key != "step":
                vals = [float(r[key]) if r[key] not in ("", None) else np.nan for r in ev]
                axes[1].plot(steps, vals, "o-", label=key)
        axes[1].legend(fontsize=7)
    axes[1].set_xlabel("step")
    axes[1].set_title("held-out evaluation")
    save_png(fig, out)


def mapper_figure(out: str | Path, rgb: np.ndarray, pred: np.ndarray, true, title: str = "") -> None:
    """Frames with the predicted and the true egocentric patches side by side (one row per frame): grey
    explored, black obstacle, white unknown; the agent at the bottom centre, looking up. ``true`` is one
    label (N, 2, V, V) (the depth projection) or a dict of them by column title."""

    def paint(ego):
        img = np.ones(ego.shape[1:] + (3,), np.float32)
        img[ego[1] > 0] = 0.75
        img[ego[0] > 0] = 0.0
        return img

    labels = true if isinstance(true, dict) else {"depth projection": true}
    n, m = len(rgb), 2 + len(labels)
    fig, axes = plt.subplots(n, m, figsize=(2.2 * m, 2.2 * n), dpi=100, squeeze=False)
    for i in range(n):
        cols = [(rgb[i], "RGB"), (paint(pred[i]), "predicted")] + [(paint(v[i]), k) for k, v in labels.items()]
        for j, (im, name) in enumerate(cols):
            ax = axes[i, j]
            ax.imshow(im, interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=9)
    save_png(fig, out)


def generalization_figure(out: str | Path, rows: list[dict], sets: list[str], arms: list[str]) -> None:
    """The out-of-distribution report (``ans_debit.runs.generalization``) as a PNG: per scene set, the success rate of
    every arm with its 95% interval (top), and the mapper's per-frame obstacle IoU and the episode map's obstacle
    IoU (bottom)."""
    got = {(r["set"], r["arm"]): r for r in rows}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(6.4, 1.6 * len(sets) + 2), 6.4), dpi=120, sharex=True)
    width = 0.8 / max(1, len(arms))
    cmap = plt.get_cmap("tab10")
    x = np.arange(len(sets))
    for k, arm in enumerate(arms):
        rs = [got.get((s, arm)) for s in sets]
        off = x - 0.4 + width * (k + 0.5)
        sr = np.array([np.nan if r is None or r["success_rate"] is None else r["success_rate"] for r in rs])
        lo = np.array(
            [np.nan if r is None or not r.get("success_rate_ci95") else r["success_rate_ci95"][0] for r in rs]
        )
        hi = np.array(
            [np.nan if r is None or not r.get("success_rate_ci95") else r["success_rate_ci95"][1] for r in rs]
        )
        top.bar(off, sr, width, color=cmap(k), label=arm)
        top.errorbar(off, sr, yerr=[np.nan_to_num(sr - lo), np.nan_to_num(hi - sr)], fmt="none", ecolor="k", lw=0.8)
        for key, hatch in (("frame_obstacle_iou", None), ("map_obstacle_iou", "//")):
            v = np.array([np.nan if r is None or r.get(key) is None else r[key] for r in rs])
            shift = -width / 4 if hatch is None else width / 4
            bottom.bar(off + shift, v, width / 2, color=cmap(k), alpha=0.9 if hatch is None else 0.5, hatch=hatch)
    top.set_ylabel("success rate (95% interval)")
    top.set_ylim(0, 1)
    top.legend(fontsize=7, ncol=min(5, len(arms)), loc="upper right")
    top.grid(axis="y", alpha=0.3)
    top.set_title("out-of-distribution report: every arm on the same episodes", fontsize=9)
    bottom.set_ylabel("obstacle IoU: per frame (solid), episode map (hatched)", fontsize=8)
    bottom.set_ylim(0, 1)
    bottom.grid(axis="y", alpha=0.3)
    bottom.set_xticks(x)
    bottom.set_xticklabels(sets, rotation=15, fontsize=8)
    save_png(fig, out)
