import math

import numpy as np

from ans_debit.metrics import bootstrap_interval, episode_metrics, soft_spl, spl, success, summarize, wilson_interval


def test_formulas_against_hand_values():
    assert success(True, 0.99) == 1.0 and success(True, 1.0) == 0.0 and success(False, 0.1) == 0.0
    assert spl(1.0, 4.0, 5.0) == 0.8 and spl(1.0, 4.0, 3.0) == 1.0 and spl(0.0, 4.0, 4.0) == 0.0
    # soft-SPL: (1 - 1/4) * 4 / 8
    assert math.isclose(soft_spl(4.0, 1.0, 4.0, 8.0), 0.375)
    assert soft_spl(4.0, 6.0, 4.0, 8.0) == 0.0  # moved away
    m = episode_metrics(True, 4.0, 0.5, 5.0, 30)
    assert m.success == 1.0 and math.isclose(m.spl, 0.8) and math.isclose(m.soft_spl, (1 - 0.5 / 4) * 0.8)


def test_wilson_and_bootstrap():
    lo, hi = wilson_interval(8, 10)
    assert math.isclose(lo, 0.4902, abs_tol=1e-3) and math.isclose(hi, 0.9433, abs_tol=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0
    x = np.random.default_rng(0).normal(1.0, 1.0, 400)
    lo, hi = bootstrap_interval(x)
    half = 1.96 / math.sqrt(400)
    assert abs((hi - lo) / 2 - half) < 0.02 and lo < x.mean() < hi
    assert bootstrap_interval(x) == bootstrap_interval(x)


def test_summary_groups():
    recs = [
        {"success": 1.0, "spl": 0.5, "soft_spl": 0.6, "distance_to_goal": 0.2, "difficulty": "easy"},
        {"success": 0.0, "spl": 0.0, "soft_spl": 0.1, "distance_to_goal": 3.0, "difficulty": "hard"},
    ]
    s = summarize(recs)
    assert s["episodes"] == 2 and s["success_rate"] == 0.5 and s["spl"] == 0.25
    assert s["by_difficulty"]["easy"]["success_rate"] == 1.0 and s["by_difficulty"]["hard"]["episodes"] == 1
