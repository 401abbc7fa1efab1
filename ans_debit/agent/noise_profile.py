"""Detector-noise profiles: a goal detector's measured errors, replayed by the oracle perception.

``ans-debit eval rpev --profile-out FILE`` writes a profile of the detector it scores (JSON): on the pair
set, per bin of the true visibility v* (``V_EDGES``), the quantiles of the error v - v*; on the same-
apartment negatives (v* = 0, another path's goal), the quantiles of the predicted v (the false positives)
and up to ``NEGATIVE_POINTS`` of the predicted goal points (t's right and forward components: where a
false positive sends the agent); per bin of the true range ||t*|| (``RANGE_EDGES``), the quantiles of the
translation error's right (x) and forward (z) components and of the rotation error angle. ``--set
agent.oracle.profile=FILE`` gives the oracle perception those errors (``ProfileNoise``): it draws, from
the simulator's labels' bins, an error from each measured distribution (inverse CDF, linear between the
stored quantiles), times ``agent.oracle.profile_scale`` (0: the oracle, 1: the measured detector, 2: twice
its errors). A goal out of view (v* = 0) gets the negatives' v: what the detector says looking at the
apartment's other places, and (scale > 0) one of the negatives' predicted goal points in place of the true
t: a false positive points where the detector believed the goal was, not at the goal (an older profile
without those points keeps the true t plus the range's error).

The profile keeps the marginal distributions per bin. A real detector wrong about one view is wrong about
the next one too: the oracle draws once per view cell (``agent.oracle.profile_view_m`` metres and
``profile_view_deg`` degrees of heading; the same errors whenever the agent looks from there) rather than
every step, which would let a navigator average independent errors away.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

V_EDGES = (0.0, 1e-6, 0.25, 0.5, 0.75, 1.0 + 1e-6)
"""Bins of v*: {0}, (0, 0.25], ... (left-closed on the edges above 0: v* = 0 is its own bin)."""
RANGE_EDGES = (0.0, 1.0, 2.0, 4.0, math.inf)
"""Bins of the true range ||t*|| (metres)."""
QUANTILES = tuple(np.round(np.linspace(0.0, 1.0, 201), 4).tolist())
"""Stored quantiles of each distribution (every 0.5%: the tails are where false positives live)."""
NEGATIVE_POINTS = 1000
"""At most this many of the negatives' predicted (x, z) goal points are stored (an even subsample)."""
PROFILE_VERSION = 1


class ProfileError(ValueError):
    """A file that is not a noise profile (the message says why)."""


def _q(x) -> list[float] | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return None if len(x) == 0 else np.quantile(x, QUANTILES).tolist()


def _bin(value: float, edges) -> int:
    return int(np.clip(np.searchsorted(np.asarray(edges), value, side="right") - 1, 0, len(edges) - 2))


def _points(t) -> list[list[float]] | None:
    if t is None or len(t) == 0:
        return None
    t = np.asarray(t, float)
    keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), NEGATIVE_POINTS)).round().astype(int))
    return [[round(float(x), 4), round(float(z), 4)] for x, z in t[keep][:, [0, 2]]]


def make_profile(pred: dict, ps, negatives_v=None, source: str = "", negatives_t=None) -> dict:
    """The profile (module docstring) of predictions ``pred`` (t, R, v) on the pair set ``ps``;
    ``negatives_v`` / ``negatives_t``: the predicted v and t (N, 3) on the same-apartment negatives."""
    v_true, v_pred = np.asarray(ps.v, float), np.asarray(pred["v"], float)
    t_true, t_pred = np.asarray(ps.t, float), np.asarray(pred["t"], float)
    rng = np.linalg.norm(t_true, axis=1)
    vb = np.array([_bin(v, V_EDGES) for v in v_true])
    rb = np.array([_bin(r, RANGE_EDGES) for r in rng])
    from perception.rpev_metrics import rotation_error_deg

    rot = rotation_error_deg(np.asarray(pred["R"], float), np.asarray(ps.R, float))
    return {
        "version": PROFILE_VERSION,
        "source": source,
        "quantiles": list(QUANTILES),
        "v_edges": [e if math.isfinite(e) else None for e in V_EDGES],
        "range_edges": [e if math.isfinite(e) else None for e in RANGE_EDGES],
        "v_error": [_q(v_pred[vb == k] - v_true[vb == k]) for k in range(len(V_EDGES) - 1)],
        "v_error_pairs": [int((vb == k).sum()) for k in range(len(V_EDGES) - 1)],
        "negatives_v": _q(negatives_v) if negatives_v is not None else None,
        "negatives_pairs": 0 if negatives_v is None else int(len(negatives_v)),
        "negatives_t_xz": _points(negatives_t),
        "t_error_x": [_q((t_pred - t_true)[rb == k, 0]) for k in range(len(RANGE_EDGES) - 1)],
        "t_error_z": [_q((t_pred - t_true)[rb == k, 2]) for k in range(len(RANGE_EDGES) - 1)],
        "rotation_error_deg": [_q(rot[rb == k]) for k in range(len(RANGE_EDGES) - 1)],
        "range_pairs": [int((rb == k).sum()) for k in range(len(RANGE_EDGES) - 1)],
    }


def read_profile(path: str | Path) -> dict:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProfileError(f"noise profile '{path}' is not readable JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("version") != PROFILE_VERSION or "v_error" not in doc:
        raise ProfileError(
            f"'{path}' is not a noise profile (version {PROFILE_VERSION}); write one with "
            "'ans-debit eval rpev --profile-out FILE'"
        )
    return doc


class ProfileNoise:
    """Draws a profile's errors for one oracle reading (module docstring)."""

    def __init__(self, profile: dict, scale: float, rng: np.random.Generator):
        self.p, self.scale, self.rng = profile, float(scale), rng
        self.q = np.asarray(profile["quantiles"], float)

    def _draw(self, rng: np.random.Generator, quantiles, fallback: float = 0.0) -> float:
        if quantiles is None:
            return fallback
        return float(np.interp(rng.random(), self.q, np.asarray(quantiles, float)))

    def __call__(
        self, t: np.ndarray, R: np.ndarray, v: float, key: tuple[int, ...] | None = None
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Noisy (t, R, v) of the labels (t, R, v). ``key`` (non-negative ints after the first): draw from a
        generator seeded by it instead of the running one, so the same key gets the same errors."""
        rng = self.rng if key is None else np.random.default_rng([int(k) % 2**32 for k in key])
        s = self.scale
        kv = _bin(v, V_EDGES)
        if kv == 0 and self.p.get("negatives_v") is not None:
            v_out = s * self._draw(rng, self.p["negatives_v"])  # out of view: what it says of other places
        else:
            v_out = v + s * self._draw(rng, self.p["v_error"][kv])
        kr = _bin(float(np.linalg.norm(t)), RANGE_EDGES)
        t = np.array(t, float)
        points = self.p.get("negatives_t_xz")
        if kv == 0 and points and s > 0:  # a false positive points where the detector believed the goal was
            t[0], t[2] = points[int(rng.integers(len(points)))]
        else:
            t[0] += s * self._draw(rng, self.p["t_error_x"][kr])
            t[2] += s * self._draw(rng, self.p["t_error_z"][kr])
        ang = math.radians(s * self._draw(rng, self.p["rotation_error_deg"][kr])) * (1 if rng.random() < 0.5 else -1)
        c, si = math.cos(ang), math.sin(ang)
        yaw = np.array([[c, 0.0, si], [0.0, 1.0, 0.0], [-si, 0.0, c]])
        return t, yaw @ np.asarray(R, float), float(np.clip(v_out, 0.0, 1.0))
