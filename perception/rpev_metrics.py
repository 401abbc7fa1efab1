"""RPEV metrics (DEBiT, Bono et al. 2024, section 4), on arrays of predictions and labels.

- Pose accuracy at (1 m, 10 deg) and (2 m, 20 deg): the percentage of pairs with v* > tau whose translation
  error ||t - t*|| and rotation error angle(R^T R*) are both within the bounds (tau = 0.1 by default: the
  goal is at least a tenth visible, so a pose can be read from the images).
- Visibility accuracy: the percentage of all pairs with |v - v*| <= 0.05; the mean absolute error of v.
- The switch: for each threshold T, precision and recall of "v > T" against "v* > T" (what the navigator's
  explore -> seek switch relies on).

- Same-apartment negatives (``negative_scores``): views paired with the goal view of another path of the
  same apartment that neither sees the other; the false-positive rate of the switch on them.

- Range (``range_scores``, ``by_range``): for the pairs with v* > tau, per bin of the true distance to the
  goal camera, the median predicted and true distance and the median signed error ||t|| - ||t*|| (the range
  bias: negative, the detector places the goal too near, and a navigator stops short).

Each overall and per geodesic part, with its number of pairs. A value that does not exist (no pair in a
group) is None.
"""

from __future__ import annotations

import numpy as np

SWITCH_THRESHOLDS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def rotation_error_deg(R_pred: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """(P,) angle of R_pred^T R_true in degrees; (P, 3, 3) inputs."""
    tr = np.einsum("pij,pij->p", R_pred, R_true)  # trace(R_pred^T R_true)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def _pct(mask: np.ndarray) -> float | None:
    return None if mask.size == 0 else float(100.0 * mask.mean())


def switch_scores(v_pred: np.ndarray, v_true: np.ndarray, thresholds=SWITCH_THRESHOLDS) -> dict:
    out = {}
    for T in thresholds:
        p, t = v_pred > T, v_true > T
        tp, fp, fn = int((p & t).sum()), int((p & ~t).sum()), int((~p & t).sum())
        out[f"{T:.1f}"] = {
            "precision": None if tp + fp == 0 else tp / (tp + fp),
            "recall": None if tp + fn == 0 else tp / (tp + fn),
            "tp": tp,
            "fp": fp,
            "fn": fn,
        }
    return out


def negative_scores(v_pred: np.ndarray, thresholds=SWITCH_THRESHOLDS) -> dict:
    """Pairs whose goal is not visible (v* = 0: the same-apartment negatives): the share of them that would
    switch, "v > T", for each threshold T (the false-positive rate), and the mean predicted v."""
    v = np.asarray(v_pred, float)
    return {
        "pairs": int(len(v)),
        "v_mean": None if len(v) == 0 else float(v.mean()),
        "false_positive_rate": {f"{T:.1f}": None if len(v) == 0 else float((v > T).mean()) for T in thresholds},
    }


RANGE_BINS_M = (1.0, 2.0, 3.0, 5.0)
"""Upper edges (metres) of the first four true-range bins of ``range_scores``; the last bin is open."""


def _range_bin_names() -> list[str]:
    edges = (0.0, *RANGE_BINS_M)
    return [f"{a:g}-{b:g}m" for a, b in zip(edges, edges[1:])] + [f">={RANGE_BINS_M[-1]:g}m"]


def range_scores(t_pred, t_true, v_true, tau: float = 0.1) -> dict:
    """Per bin of true range (``RANGE_BINS_M``) over the pairs with v* > tau: ``pairs``, the median true and
    predicted range and the median of ``||t|| - ||t*||`` (``range_bias_m``); None where a bin is empty."""
    d_true = np.linalg.norm(np.asarray(t_true, float), axis=1)
    d_pred = np.linalg.norm(np.asarray(t_pred, float), axis=1)
    keep = np.asarray(v_true, float) > tau
    bins = np.searchsorted(np.asarray(RANGE_BINS_M), d_true, side="right")
    out = {}
    for b, name in enumerate(_range_bin_names()):
        sel = keep & (bins == b)
        empty = not sel.any()
        out[name] = {
            "pairs": int(sel.sum()),
            "median_true_m": None if empty else float(np.median(d_true[sel])),
            "median_pred_m": None if empty else float(np.median(d_pred[sel])),
            "range_bias_m": None if empty else float(np.median(d_pred[sel] - d_true[sel])),
        }
    return out


def rpev_scores(t_pred, R_pred, v_pred, t_true, R_true, v_true, tau: float = 0.1) -> dict:
    """The metrics of one group of pairs (module docstring)."""
    t_err = np.linalg.norm(t_pred - t_true, axis=1)
    r_err = rotation_error_deg(R_pred, R_true)
    pose = v_true > tau
    vis_err = np.abs(v_pred - v_true)
    return {
        "pairs": int(len(v_true)),
        "pose_pairs": int(pose.sum()),
        "pose_acc_1m10deg": _pct(((t_err <= 1.0) & (r_err <= 10.0))[pose]),
        "pose_acc_2m20deg": _pct(((t_err <= 2.0) & (r_err <= 20.0))[pose]),
        "median_t_error_m": None if not pose.any() else float(np.median(t_err[pose])),
        "median_R_error_deg": None if not pose.any() else float(np.median(r_err[pose])),
        "vis_acc": _pct(vis_err <= 0.05),
        "vis_mae": None if len(v_true) == 0 else float(vis_err.mean()),
        "switch": switch_scores(v_pred, v_true),
    }


def evaluate(pred: dict, labels: dict, part: np.ndarray, part_names, tau: float = 0.1) -> dict:
    """``pred`` and ``labels`` hold ``t`` (P, 3), ``R`` (P, 3, 3), ``v`` (P,); overall and per part."""
    args = [
        np.asarray(pred["t"]),
        np.asarray(pred["R"]),
        np.asarray(pred["v"], float),
        np.asarray(labels["t"]),
        np.asarray(labels["R"]),
        np.asarray(labels["v"], float),
    ]
    out = rpev_scores(*args, tau=tau)
    out["tau"] = tau
    out["by_range"] = range_scores(args[0], args[3], args[5], tau)
    out["by_part"] = {}
    for k, name in enumerate(part_names):
        sel = np.asarray(part) == k
        out["by_part"][name] = rpev_scores(*(a[sel] for a in args), tau=tau)
    return out
