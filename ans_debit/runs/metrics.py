"""Navigation metrics as pure functions (habitat-lab's definitions) and summaries with 95% intervals.

- Success (Anderson et al. 2018; habitat ``Success``): 1 if the agent called STOP with geodesic distance
  to the goal below ``success_distance`` (1.0 m), else 0.
- SPL (Anderson et al. 2018): ``S * l / max(p, l)``, l = shortest-path (geodesic) length from the start,
  p = length of the path actually walked (sum of per-step displacements).
- Soft-SPL (habitat ``SoftSPL``): ``max(0, 1 - d_T / d_0) * l / max(p, l)``, d_0 / d_T = geodesic distance
  to the goal at the start / at the end; it does not require STOP.
- DTG: geodesic distance to the goal at the end of the episode.

Summary intervals: Wilson score interval for the success rate (a proportion); percentile bootstrap of
the mean (2,000 resamples, fixed seed, so summaries are reproducible) for SPL, soft-SPL and DTG.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def success(called_stop: bool, final_geodesic_m: float, success_distance_m: float = 1.0) -> float:
    """1.0 if STOP was called within ``success_distance_m`` of the goal (geodesic), else 0.0."""
    return float(bool(called_stop) and final_geodesic_m < success_distance_m)


def path_efficiency(shortest_m: float, path_length_m: float) -> float:
    """``l / max(p, l)``: 1 when the walked path is no longer than the shortest one (a walked path shorter
    than the geodesic, possible when the start was snapped onto the grid, counts as 1). Edge cases:
    l = 0 and p = 0 (started on the goal, did not move) is 1; l = 0 and p > 0 is 0, as habitat's formula
    gives; an infinite l (unreachable goal) is 0."""
    if not math.isfinite(shortest_m):
        return 0.0
    if shortest_m <= 0:
        return 1.0 if path_length_m <= 0 else 0.0
    return shortest_m / max(path_length_m, shortest_m)


def spl(succ: float, shortest_m: float, path_length_m: float) -> float:
    """Success weighted by path length: S * l / max(p, l) (edge cases in ``path_efficiency``)."""
    return float(succ) * path_efficiency(shortest_m, path_length_m)


def soft_spl(start_geodesic_m: float, final_geodesic_m: float, shortest_m: float, path_length_m: float) -> float:
    """max(0, 1 - d_T / d_0) * l / max(p, l). With d_0 = 0 the progress term is 1 if d_T = 0, else 0; an
    infinite d_T gives 0; an infinite d_0 or l (unreachable goal) gives 0."""
    if not (math.isfinite(final_geodesic_m) and math.isfinite(start_geodesic_m)):
        return 0.0
    if start_geodesic_m <= 0:
        soft = 1.0 if final_geodesic_m <= 0 else 0.0
    else:
        soft = max(0.0, 1.0 - final_geodesic_m / start_geodesic_m)
    return soft * path_efficiency(shortest_m, path_length_m)


class EpisodeMetrics(NamedTuple):
    success: float
    spl: float
    soft_spl: float
    distance_to_goal: float
    path_length: float
    steps: int


def episode_metrics(
    called_stop: bool,
    start_geodesic_m: float,
    final_geodesic_m: float,
    path_length_m: float,
    steps: int,
    success_distance_m: float = 1.0,
) -> EpisodeMetrics:
    s = success(called_stop, final_geodesic_m, success_distance_m)
    return EpisodeMetrics(
        s,
        spl(s, start_geodesic_m, path_length_m),
        soft_spl(start_geodesic_m, final_geodesic_m, start_geodesic_m, path_length_m),
        float(final_geodesic_m),
        float(path_length_m),
        int(steps),
    )


def wilson_interval(k: float, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def bootstrap_interval(x, n_resamples: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return (float("nan"), float("nan"))
    if len(x) == 1:
        return (float(x[0]), float(x[0]))
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n_resamples, len(x)))].mean(1)
    a = (1 - level) / 2
    return (float(np.quantile(means, a)), float(np.quantile(means, 1 - a)))


GROUP_ORDER = ("easy", "medium", "hard", "extra")
"""Groups are listed in this order first (the difficulty bins), then the others by name."""


def summarize(records: list[dict], group_key: str | None = "difficulty") -> dict:
    """Summary over episode records (dicts with keys success, spl, soft_spl, distance_to_goal): means with
    95% intervals, overall and per value of ``group_key``. SPL, soft-SPL and DTG are averaged over their
    finite values; ``nonfinite`` counts the values left out (None, NaN or infinite), so a DTG mean that
    skipped unreachable ends says so."""

    def one(rs):
        n = len(rs)
        if n == 0:
            return {"episodes": 0}
        s = np.array([r["success"] for r in rs], float)
        out = {"episodes": n, "success_rate": float(s.mean()), "success_rate_ci95": list(wilson_interval(s.sum(), n))}
        out["nonfinite"] = {}
        for k in ("spl", "soft_spl", "distance_to_goal"):
            v = np.array([np.nan if r[k] is None else r[k] for r in rs], float)  # None: does not exist
            fin = v[np.isfinite(v)]
            out[k] = float(fin.mean()) if len(fin) else float("nan")
            out[f"{k}_ci95"] = list(bootstrap_interval(v))
            out["nonfinite"][k] = int(len(v) - len(fin))
        return out

    out = one(records)
    if group_key:
        names = {str(r.get(group_key, "unknown")) for r in records}
        groups = [g for g in GROUP_ORDER if g in names] + sorted(names - set(GROUP_ORDER))
        out[f"by_{group_key}"] = {g: one([r for r in records if str(r.get(group_key, "unknown")) == g]) for g in groups}
    return out
