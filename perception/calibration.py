"""Range calibration of a goal detector: its predicted distance to the goal, mapped to the distance it
means.

A detector trained on few pairs regresses its distance towards the mean (the shipped encoder puts goals
3-5 m away at about 2.4 m, ``eval rpev``'s ``by_range``). Fitted on pairs (``ans-debit eval rpev
--calibration-out FILE``, on a pair set of training apartments so that the held-out ones stay held out), the
calibration is a monotone map from the predicted floor-plane distance ``hypot(t_x, t_z)`` to the median-like
true one: the isotonic (pool-adjacent-violators) regression of the true distance on the predicted one over
the pairs whose goal is visible (v* > tau, where the pose label means something), kept as ``knots`` points
at quantiles of the predicted distance, interpolated linearly between them and continued beyond the ends
with the end knots' ratio. Applied (``agent.debit.range_calibration``), it rescales t's floor-plane
components by the mapped distance over the predicted one: the bearing, the height and R are unchanged.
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


def fit(pred_t: np.ndarray, true_t: np.ndarray, v_true: np.ndarray, tau: float = 0.1, knots: int = 12) -> dict:
    """The calibration (module docstring) of predictions ``pred_t`` (N, 3) against labels ``true_t`` (N, 3)
    over the pairs with ``v_true > tau``."""
    keep = np.asarray(v_true) > tau
    d_pred, d_true = floor_distance(pred_t)[keep], floor_distance(true_t)[keep]
    ok = np.isfinite(d_pred) & np.isfinite(d_true) & (d_pred > 1e-3)
    d_pred, d_true = d_pred[ok], d_true[ok]
    if len(d_pred) < 2 * knots:
        raise CalibrationError(
            f"{len(d_pred)} pairs with the goal in view (v* > {tau}) are too few for {knots} knots; "
            "use a larger pair set"
        )
    order = np.argsort(d_pred, kind="stable")
    x, y = d_pred[order], isotonic(d_true[order])
    idx = np.unique(np.round(np.linspace(0, len(x) - 1, knots)).astype(int))
    pts = []
    for i in idx:
        if not pts or x[i] > pts[-1][0] + 1e-6:
            pts.append([float(x[i]), float(max(y[i], pts[-1][1] if pts else 0.0))])
    return {"kind": KIND, "version": VERSION, "tau": tau, "pairs": int(len(x)), "knots": pts}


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
    """The calibrated distance of predicted floor-plane distance(s) ``d`` (metres)."""
    k = np.asarray(cal["knots"], float)
    d = np.asarray(d, float)
    out = np.interp(d, k[:, 0], k[:, 1])
    lo, hi = d < k[0, 0], d > k[-1, 0]
    out = np.where(lo, d * k[0, 1] / k[0, 0], out)
    return np.where(hi, d * k[-1, 1] / k[-1, 0], out)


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
