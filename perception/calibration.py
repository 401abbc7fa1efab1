"""Range calibration of a goal detector: its predicted distance to the goal, mapped to the distance it
means.

A detector trained on few pairs regresses its distance towards the mean (the shipped encoder puts goals
3-5 m away at about 2.4 m, ``eval rpev``'s ``by_range``). Fitted on pairs (``ans-debit eval rpev
--calibration-out FILE``, on a pair set of training apartments so that the held-out ones stay held out), the
calibration is a monotone map from the predicted floor-plane distance ``hypot(t_x, t_z)`` to the true one,
fitted over the pairs the navigator acts on (predicted v >= ``min_v``) whose goal is in view (v* > tau,
where the pose label means something): bins of equal count by predicted distance, the median predicted and
true distance of each a knot, the true medians made non-decreasing (pool adjacent violators); linear
between knots, shifted by the first knot's offset below it and scaled by the last knot's ratio beyond it.
Applied (``agent.debit.range_calibration``), it rescales t's floor-plane components by the mapped distance
over the predicted one: the bearing, the height and R are unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

KIND = "ans-debit range calibration"
VERSION = 1


class CalibrationError(ValueError):
    """A calibration file that cannot be used (the message says why and what to do)."""


def isotonic(y: np.ndarray) -> np.ndarray:
    """The non-decreasing sequence nearest to ``y`` in least squares (pool adjacent violators, unit weights)."""
    vals: list[float] = []
    counts: list[int] = []
    for v in np.asarray(y, float):
        vals.append(float(v))
        counts.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            n = counts[-2] + counts[-1]
            vals[-2] = (vals[-2] * counts[-2] + vals[-1] * counts[-1]) / n
            counts[-2] = n
            vals.pop(), counts.pop()
    return np.repeat(vals, counts)


def floor_distance(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, float)
    return np.hypot(t[..., 0], t[..., 2])


def fit(
    pred_t: np.ndarray,
    true_t: np.ndarray,
    v_true: np.ndarray,
    v_pred: np.ndarray | None = None,
    tau: float = 0.1,
    min_v: float = 0.5,
    per_knot: int = 30,
    max_knots: int = 12,
) -> dict:
    """The calibration (module docstring) of predictions ``pred_t`` (N, 3) against labels ``true_t`` (N, 3)
    over the pairs the navigator acts on with a meaningful pose label: ``v_true > tau`` and ``v_pred >=
    min_v`` (the detector says it sees the goal). The pairs sorted by predicted distance are cut into equal
    bins of at least ``per_knot`` (at most ``max_knots`` bins); each bin gives a knot (median predicted, median
    true distance), made non-decreasing by the isotonic fit."""
    keep = np.asarray(v_true) > tau
    if v_pred is not None:
        keep &= np.asarray(v_pred) >= min_v
    d_pred, d_true = floor_distance(pred_t)[keep], floor_distance(true_t)[keep]
    ok = np.isfinite(d_pred) & np.isfinite(d_true) & (d_pred > 1e-3)
    d_pred, d_true = d_pred[ok], d_true[ok]
    n_knots = min(max_knots, len(d_pred) // max(1, per_knot))
    if n_knots < 2:
        raise CalibrationError(
            f"{len(d_pred)} pairs with the goal in view (v* > {tau}, predicted v >= {min_v}) are too few for two "
            f"knots of {per_knot}; use a larger pair set"
        )
    order = np.argsort(d_pred, kind="stable")
    bins = np.array_split(order, n_knots)
    xs = np.array([np.median(d_pred[b]) for b in bins])
    ys = isotonic(np.array([np.median(d_true[b]) for b in bins]))
    pts = []
    for x, y in zip(xs, ys):
        if not pts or x > pts[-1][0] + 1e-6:
            pts.append([float(x), float(y)])
    if len(pts) < 2:
        raise CalibrationError("the predicted distances are all the same; no calibration can be fitted")
    return {"kind": KIND, "version": VERSION, "tau": tau, "min_v": min_v, "pairs": int(len(d_pred)), "knots": pts}


def check(doc: object, where: str) -> dict:
    """``doc`` if it is a usable calibration, else ``CalibrationError``."""
    if not isinstance(doc, dict) or doc.get("kind") != KIND:
        raise CalibrationError(
            f"'{where}' is not a range calibration (write one with 'ans-debit eval rpev --calibration-out')"
        )
    if doc.get("version") != VERSION:
        raise CalibrationError(
            f"'{where}' is a version {doc.get('version')} calibration; this ans-debit reads {VERSION}"
        )
    k = doc.get("knots")
    try:
        arr = np.asarray(k, float)
    except (TypeError, ValueError):
        arr = np.zeros((0,))
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 2 or not np.isfinite(arr).all():
        raise CalibrationError(f"'{where}': knots must be at least 2 finite [predicted_m, true_m] pairs")
    if (np.diff(arr[:, 0]) <= 0).any() or (np.diff(arr[:, 1]) < 0).any() or (arr <= 0).any():
        raise CalibrationError(f"'{where}': knots must be positive, predicted increasing and true non-decreasing")
    return doc


def load(path: str | Path) -> dict:
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"range calibration '{p}' does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CalibrationError(f"range calibration '{p}' is not readable JSON ({e})") from None
    return check(doc, str(p))


def mapped_distance(d: np.ndarray | float, cal: dict) -> np.ndarray:
    """The calibrated distance of predicted floor-plane distance(s) ``d`` (metres): linear between the knots;
    below the first, shifted by its offset (never below zero); beyond the last, scaled by its ratio."""
    k = np.asarray(cal["knots"], float)
    d = np.asarray(d, float)
    out = np.interp(d, k[:, 0], k[:, 1])
    out = np.where(d < k[0, 0], np.maximum(d + (k[0, 1] - k[0, 0]), 0.0), out)
    return np.where(d > k[-1, 0], d * k[-1, 1] / k[-1, 0], out)


def apply(t: np.ndarray, cal: dict) -> np.ndarray:
    """t (3,) or (N, 3) with its floor-plane components rescaled to the calibrated distance."""
    t = np.array(t, float)
    d = floor_distance(t)
    s = np.where(d > 1e-6, mapped_distance(d, cal) / np.maximum(d, 1e-6), 1.0)
    t[..., 0] *= s
    t[..., 2] *= s
    return t


def describe(cal: dict) -> str:
    k = cal["knots"]
    return ", ".join(f"{a:.2f}->{b:.2f}" for a, b in (k[0], k[len(k) // 2], k[-1])) + f" m ({cal.get('pairs')} pairs)"
