"""The goal detector's range calibration (``perception.calibration``): the isotonic fit against its closed
form, a known bias recovered, the rescaling keeps the bearing, the file checks, and the wiring into
``eval rpev`` and the navigator's DEBiT component."""

from __future__ import annotations

import json

import numpy as np
import pytest

from perception import calibration as C
from tests.test_rundir import assert_one_line_error, call


def _isotonic_by_formula(y):
    """The least-squares non-decreasing fit's closed form: x_i = max over j <= i of min over k >= i of
    mean(y[j..k])."""
    y = np.asarray(y, float)
    n = len(y)
    return np.array([max(min(y[j : k + 1].mean() for k in range(i, n)) for j in range(i + 1)) for i in range(n)])


def test_isotonic_matches_the_closed_form():
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 17, 40):
        y = rng.normal(size=n).cumsum() * rng.choice([-1, 1]) + rng.normal(size=n)
        np.testing.assert_allclose(C.isotonic(y), _isotonic_by_formula(y), atol=1e-12)
    assert list(C.isotonic([3.0, 1.0, 2.0])) == [2.0, 2.0, 2.0]


def _pairs(n=600, scale=1.6, seed=1):
    """A detector that puts every goal at 1 / scale of its distance (plus noise), in random directions."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.3, 5.0, n)
    a = rng.uniform(-np.pi, np.pi, n)
    true_t = np.stack([d * np.sin(a), rng.normal(0, 0.05, n), -d * np.cos(a)], 1)
    dp = d / scale * np.exp(rng.normal(0, 0.05, n))
    pred_t = np.stack([dp * np.sin(a), true_t[:, 1], -dp * np.cos(a)], 1)
    v = np.where(rng.random(n) < 0.8, rng.uniform(0.2, 1.0, n), 0.0)
    return pred_t, true_t, v


def test_fit_recovers_a_shrunk_range_and_apply_keeps_the_bearing():
    pred_t, true_t, v = _pairs()
    v_pred = np.clip(v + 0.1, 0, 1)
    cal = C.fit(pred_t, true_t, v, v_pred, tau=0.1, min_v=0.5)
    assert cal["pairs"] == int(((v > 0.1) & (v_pred >= 0.5)).sum())
    k = np.asarray(cal["knots"])
    assert (np.diff(k[:, 0]) > 0).all() and (np.diff(k[:, 1]) >= 0).all()
    for d in (0.5, 1.0, 2.0, 2.8):
        assert C.mapped_distance(d, cal) == pytest.approx(1.6 * d, rel=0.08)
    assert C.mapped_distance(10.0, cal) == pytest.approx(10.0 * k[-1, 1] / k[-1, 0])  # beyond: the end ratio
    assert C.mapped_distance(0.01, cal) == pytest.approx(max(0.0, 0.01 + k[0, 1] - k[0, 0]))  # below: the offset
    t = np.array([0.6, -0.2, -0.8])  # 1 m ahead-right, 20 cm low
    out = C.apply(t, cal)
    assert np.hypot(out[0], out[2]) == pytest.approx(float(C.mapped_distance(1.0, cal)))
    assert np.arctan2(out[0], out[2]) == pytest.approx(np.arctan2(t[0], t[2]))
    assert out[1] == t[1]
    np.testing.assert_allclose(C.apply(pred_t[:3], cal)[1], C.apply(pred_t[1], cal))
    with pytest.raises(C.CalibrationError, match="too few"):
        C.fit(pred_t[:40], true_t[:40], v[:40])


def test_bad_files_are_refused_with_what_to_do(tmp_path):
    p = tmp_path / "c.json"
    for doc, msg in (
        ({"kind": "other"}, "is not a range calibration"),
        ({"kind": C.KIND, "version": 7, "knots": [[1, 1], [2, 2]]}, "version 7"),
        ({"kind": C.KIND, "version": 1, "knots": [[1, 1]]}, "at least 2"),
        ({"kind": C.KIND, "version": 1, "knots": [[2, 1], [1, 2]]}, "predicted increasing"),
    ):
        p.write_text(json.dumps(doc))
        with pytest.raises(C.CalibrationError, match=msg):
            C.load(p)
    with pytest.raises(C.CalibrationError, match="does not exist"):
        C.load(tmp_path / "none.json")
    p.write_text("{")
    with pytest.raises(C.CalibrationError, match="not readable JSON"):
        C.load(p)


def test_the_debit_component_maps_its_distances(tmp_path):
    from ans_debit.agent.components import DebitPerception
    from ans_debit.agent.config import DebitPerceptionConfig

    doubling = {"kind": C.KIND, "version": 1, "knots": [[1e-4, 2e-4], [100.0, 200.0]]}  # twice as far
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(doubling))
    rng = np.random.default_rng(0)
    goal = rng.integers(0, 256, (112, 112, 3), dtype=np.uint8)
    obs = {"rgb": rng.integers(0, 256, (112, 112, 3), dtype=np.uint8)}
    plain, scaled = (
        DebitPerception(DebitPerceptionConfig()),
        DebitPerception(DebitPerceptionConfig(range_calibration=str(path))),
    )
    plain.reset(goal), scaled.reset(goal)
    a, b = plain(obs), scaled(obs)
    assert b.t[0] == pytest.approx(2 * a.t[0]) and b.t[2] == pytest.approx(2 * a.t[2]) and b.t[1] == a.t[1]
    assert b.v == a.v and np.array_equal(a.R, b.R)


def test_eval_rpev_writes_a_calibration_and_runs_refuse_a_bad_one(tmp_path, capsys):
    from tests.test_pairs import SCENES

    out = tmp_path / "cal.json"
    args = ["eval", "rpev", "--scenes", ",".join(SCENES), "--pairs", "120", "--goals", "6", "--tau", "0.0", "--json"]
    code, so, err = call(
        capsys, *args, "--calibration-out", out, "--calibration-min-v", "0", "--calibration-per-knot", "10"
    )
    assert code == 0, err
    cal = C.load(out)
    assert cal["checkpoint_sha256"] and cal["pairs_sha256"] == json.loads(so)["pairs_sha256"]
    code, so2, err = call(capsys, *args, "--range-calibration", out)
    assert code == 0, err
    r1, r2 = json.loads(so), json.loads(so2)
    assert r2["range_calibration"] == str(out) and r2["vis_mae"] == r1["vis_mae"]  # v untouched, t mapped
    assert r2["median_t_error_m"] != r1["median_t_error_m"]
    code, _, err = call(
        capsys, "eval", "rpev", "--predictor", "oracle", "--scenes", SCENES[0], "--range-calibration", out
    )
    assert_one_line_error(code, err, "applies to a DEBiT checkpoint")
    bad = tmp_path / "bad.json"
    bad.write_text("[]")
    code, _, err = call(
        capsys, "run", "--episodes", "1", "--set", f"agent.debit.range_calibration={bad}", "--out", tmp_path / "r"
    )
    assert_one_line_error(code, err, "is not a range calibration")
    assert not (tmp_path / "r" / "episodes.jsonl").exists()
