"""Metrics against hand-worked values for every branch, and intervals against reference computations."""

import math
from statistics import NormalDist

import numpy as np
import pytest

from ans_debit.runs.config import RunConfig
from ans_debit.runs.evaluation import summarize_run
from ans_debit.runs.metrics import (
    bootstrap_interval,
    episode_metrics,
    path_efficiency,
    soft_spl,
    spl,
    success,
    summarize,
    wilson_interval,
)

INF = math.inf


@pytest.mark.parametrize(
    "stop,d,expect",
    [(True, 0.99, 1.0), (True, 1.0, 0.0), (True, 1.01, 0.0), (False, 0.1, 0.0), (True, INF, 0.0), (True, 0.0, 1.0)],
)
def test_success(stop, d, expect):
    assert success(stop, d) == expect


@pytest.mark.parametrize(
    "s,l,p,expect",
    [
        (1.0, 4.0, 5.0, 0.8),  # longer walk: l / p
        (1.0, 4.0, 4.0, 1.0),
        (1.0, 4.0, 3.0, 1.0),  # walked less than the geodesic (a snapped start): capped at 1
        (0.0, 4.0, 4.0, 0.0),  # failure
        (1.0, 0.0, 0.0, 1.0),  # started on the goal and did not move: 0/0 taken as 1
        (1.0, 0.0, 2.0, 0.0),  # started on the goal and walked away: habitat's 0 / 2
        (1.0, INF, 3.0, 0.0),  # unreachable goal
        (1.0, 2.5, 10.0, 0.25),
        (1.0, 0.5, 1.0, 0.5),  # short episodes are no edge case
        (1.0, 0.0, 0.5, 0.0),
        (1.0, -1.0, 2.0, 0.0),  # a negative l (a corrupt record) counts as zero
    ],
)
def test_spl(s, l, p, expect):
    assert spl(s, l, p) == expect


@pytest.mark.parametrize(
    "d0,dT,l,p,expect",
    [
        (4.0, 1.0, 4.0, 8.0, 0.375),  # (1 - 1/4) * 4/8
        (4.0, 6.0, 4.0, 8.0, 0.0),  # ended farther than it started
        (4.0, 0.0, 4.0, 4.0, 1.0),
        (4.0, 2.0, 4.0, 2.0, 0.5),  # walked less than the geodesic: efficiency 1
        (4.0, INF, 4.0, 4.0, 0.0),  # ended somewhere unreachable
        (0.0, 0.0, 0.0, 0.0, 1.0),  # started on the goal, stayed
        (0.0, 0.5, 0.0, 1.0, 0.0),  # started on the goal, walked away
        (INF, 1.0, INF, 5.0, 0.0),  # unreachable from the start
        (INF, 1.0, 3.0, 3.0, 0.0),  # ... whatever l says
        (0.0, 0.5, 2.0, 2.0, 0.0),  # started on the goal and ended 0.5 m away
        (0.5, 0.25, 0.5, 0.5, 0.5),  # a short episode: half the way
    ],
)
def test_soft_spl(d0, dT, l, p, expect):
    assert soft_spl(d0, dT, l, p) == expect


def test_episode_metrics_combines_them():
    m = episode_metrics(True, 4.0, 0.5, 5.0, 30)
    assert m == (1.0, 0.8, (1 - 0.5 / 4) * 0.8, 0.5, 5.0, 30)
    m = episode_metrics(False, 4.0, 0.5, 5.0, 30)  # no STOP: no success, soft-SPL still counts progress
    assert m.success == 0.0 and m.spl == 0.0 and m.soft_spl == (1 - 0.5 / 4) * 0.8
    assert episode_metrics(True, 4.0, 0.5, 5.0, 30, success_distance_m=0.25).success == 0.0
    assert episode_metrics(True, 4.0, 1.5, 5.0, 30).success == 0.0  # the default success distance is 1 m
    assert path_efficiency(3.0, 6.0) == 0.5


def wilson_reference(k, n, level=0.95):
    """The Wilson interval as the roots of (k/n - p)^2 = z^2 p (1 - p) / n (a quadratic in p)."""
    z = NormalDist().inv_cdf(0.5 + level / 2)
    ph = k / n
    a = 1 + z * z / n
    b = -(2 * ph + z * z / n)
    c = ph * ph
    disc = math.sqrt(max(b * b - 4 * a * c, 0.0))
    return (-b - disc) / (2 * a), (-b + disc) / (2 * a)


@pytest.mark.parametrize("k,n", [(8, 10), (0, 10), (10, 10), (407, 420), (1, 3), (244, 420)])
def test_wilson_interval_against_the_quadratic(k, n):
    lo, hi = wilson_interval(k, n)
    rlo, rhi = wilson_reference(k, n)
    assert math.isclose(lo, max(rlo, 0.0), abs_tol=1e-6) and math.isclose(hi, min(rhi, 1.0), abs_tol=1e-6)
    assert wilson_interval(0, 0) != wilson_interval(0, 0)  # NaN: no episodes, no interval


def test_wilson_interval_stays_inside_the_unit_interval():
    # (rounding puts the unclipped bounds a hair outside [0, 1] for these n)
    assert wilson_interval(0, 7)[0] == 0.0 and wilson_interval(0, 28)[0] == 0.0
    assert wilson_interval(100, 100)[1] == 1.0 and wilson_interval(10, 10)[1] <= 1.0


def test_bootstrap_interval_is_the_percentile_bootstrap():
    x = np.random.default_rng(0).exponential(2.0, 57)
    rng = np.random.default_rng(0)  # the documented fixed seed
    means = x[rng.integers(0, len(x), (2000, len(x)))].mean(1)
    ref = (np.quantile(means, 0.025), np.quantile(means, 0.975))
    assert bootstrap_interval(x) == pytest.approx(ref, rel=0, abs=1e-12)


def test_bootstrap_interval_has_the_95_percent_level():
    """For a large sample the percentile bootstrap of the mean matches the normal-theory interval
    mean +- z_0.975 s / sqrt(n); a 90% level would be 16% narrower."""
    x = np.random.default_rng(1).normal(1.0, 2.0, 2000)
    lo, hi = bootstrap_interval(x)
    half = NormalDist().inv_cdf(0.975) * x.std(ddof=1) / math.sqrt(len(x))
    assert abs((hi - lo) / 2 / half - 1) < 0.06 and math.isclose((lo + hi) / 2, x.mean(), abs_tol=0.2 * half)
    lo9, hi9 = bootstrap_interval(x, level=0.9)
    assert abs((hi9 - lo9) / 2 / (NormalDist().inv_cdf(0.95) * x.std(ddof=1) / math.sqrt(len(x))) - 1) < 0.06


def test_bootstrap_edge_cases():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean of an empty slice
        assert bootstrap_interval([3.0]) == (3.0, 3.0)
        assert all(math.isnan(v) for v in bootstrap_interval([]))
    assert bootstrap_interval([1.0, 3.0]) == (1.0, 3.0)  # resamples of two values: 1, 2 or 3
    assert bootstrap_interval([1.0, INF, np.nan, 3.0]) == bootstrap_interval([1.0, 3.0])
    x = np.random.default_rng(2).normal(0.0, 1.0, 3000)
    lo, hi = bootstrap_interval(x, level=0.5)  # the level is honoured below 0.9 too
    assert abs((hi - lo) / 2 / (NormalDist().inv_cdf(0.75) / math.sqrt(len(x))) - 1) < 0.08


def rec(success, spl, soft, dtg, difficulty="easy", **kw):
    return {"success": success, "spl": spl, "soft_spl": soft, "distance_to_goal": dtg, "difficulty": difficulty, **kw}


def test_summary_by_hand_with_groups_in_bin_order():
    recs = [rec(1.0, 0.5, 0.6, 0.2, "hard"), rec(0.0, 0.0, 0.1, 3.0, "easy"), rec(1.0, 1.0, 1.0, 0.4, "medium")]
    s = summarize(recs)
    assert s["episodes"] == 3 and s["success_rate"] == 2 / 3 and s["spl"] == 0.5
    assert math.isclose(s["distance_to_goal"], 3.6 / 3)
    assert list(s["by_difficulty"]) == ["easy", "medium", "hard"]
    assert s["by_difficulty"]["easy"]["success_rate"] == 0.0 and s["by_difficulty"]["hard"]["spl"] == 0.5
    assert s["success_rate_ci95"] == list(wilson_interval(2, 3))
    # groups other than the bins come after them; keys built at run time (not interned) are matched by value
    built = "".join(["me", "dium"])
    s = summarize([rec(1.0, 1.0, 1.0, 0.1, built), rec(0.0, 0.0, 0.0, 2.0, "unknown"), rec(1.0, 1.0, 1.0, 0.1, "easy")])
    assert list(s["by_difficulty"]) == ["easy", "medium", "unknown"]
    assert s["by_difficulty"]["medium"]["episodes"] == 1 and s["by_difficulty"]["unknown"]["success_rate"] == 0.0


def test_summary_with_infinite_and_missing_values():
    recs = [rec(0.0, 0.0, 0.0, INF), rec(1.0, 0.8, 0.9, 0.5), rec(0.0, 0.0, 0.2, None), rec(1.0, 0.6, None, 0.3)]
    s = summarize(recs)
    assert s["episodes"] == 4 and s["success_rate"] == 0.5
    assert s["distance_to_goal"] == 0.4 and s["nonfinite"] == {"spl": 0, "soft_spl": 1, "distance_to_goal": 2}
    assert math.isclose(s["soft_spl"], (0.0 + 0.9 + 0.2) / 3) and s["spl"] == 0.35
    empty = summarize([])
    assert empty == {"episodes": 0, "by_difficulty": {}}


def test_switch_statistics_on_constructed_lines():
    lines = [
        rec(1.0, 0.5, 0.5, 0.3, index=0, switch_step=40, false_switch=False),
        rec(0.0, 0.0, 0.1, 4.0, index=1, switch_step=10, false_switch=True),
        rec(0.0, 0.0, 0.0, 6.0, index=2, switch_step=None, false_switch=None),
        rec(1.0, 0.7, 0.7, 0.2, index=3, switch_step=100, false_switch=False),
    ]
    s = summarize_run(lines, RunConfig())
    assert s["switched_fraction"] == 0.75 and s["mean_switch_step"] == 50.0 and s["false_switch_rate"] == 1 / 3
    assert s["wrong_stop_rate"] is None  # lines without the field (runs before it existed)
    stops = [dict(r, wrong_stop=w) for r, w in zip(lines, (False, True, False, False))]
    assert summarize_run(stops, RunConfig())["wrong_stop_rate"] == 0.25  # over all episodes
    none = summarize_run([rec(0.0, 0.0, 0.0, 5.0, index=0, switch_step=None, false_switch=None)], RunConfig())
    assert none["switched_fraction"] == 0.0 and none["mean_switch_step"] is None and none["false_switch_rate"] is None
