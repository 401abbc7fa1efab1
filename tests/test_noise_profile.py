"""Detector-noise profiles: the oracle's sampled errors reproduce the measured ones, bin by bin."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ans_debit.agent.noise_profile import ProfileError, ProfileNoise, make_profile, read_profile
from tests.test_rundir import assert_one_line_error, call


def _measured(n=4000, seed=0):
    """A synthetic detector on synthetic pairs: v errors that depend on the v* bin, t errors that grow with
    range, a rotation error, and false positives on negatives."""
    rng = np.random.default_rng(seed)
    v = np.concatenate([np.zeros(n // 2), rng.uniform(0.3, 0.45, n // 2)])
    rngs = rng.uniform(0.2, 6.0, n)
    t = np.stack([np.zeros(n), np.zeros(n), rngs], 1)
    ps = SimpleNamespace(v=v, t=t, R=np.repeat(np.eye(3)[None], n, 0))
    v_pred = np.where(v == 0, 0.0, v + rng.normal(0.1, 0.05, n))
    t_pred = t + np.stack([rng.laplace(0, 0.1 * rngs), np.zeros(n), rng.normal(0.3, 0.2 * rngs)], 1)
    ang = np.radians(rng.uniform(0, 30, n))
    R_pred = np.array([[[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]] for a in ang])
    neg = rng.beta(1, 6, n)  # the negatives' predicted v
    return ps, {"t": t_pred, "R": R_pred, "v": v_pred}, neg


def test_a_false_positive_points_where_the_detector_believed_the_goal_was():
    """Out of view (v* = 0), the drawn t is one of the negatives' predicted points, not the true t plus an
    error: a false positive must be able to send the agent away from the goal."""
    ps, pred, neg = _measured(n=600)
    rng = np.random.default_rng(5)
    neg_t = np.stack([rng.uniform(-3, 3, 1500), rng.normal(0, 0.1, 1500), rng.uniform(0.5, 5, 1500)], 1)
    prof = make_profile(pred, ps, neg, negatives_t=neg_t)
    assert len(prof["negatives_t_xz"]) == 1000  # an even subsample of 1500
    noise = ProfileNoise(prof, 1.0, np.random.default_rng(2))
    true_t = np.array([0.0, 0.0, 9.0])  # far from every negative's point
    draws = np.array([noise(true_t, np.eye(3), 0.0)[0] for _ in range(4000)])
    assert np.all(draws[:, 2] < 5.01)  # never the true range
    for q in (0.1, 0.5, 0.9):
        assert np.quantile(draws[:, 0], q) == pytest.approx(np.quantile(neg_t[:, 0], q), abs=0.2)
        assert np.quantile(draws[:, 2], q) == pytest.approx(np.quantile(neg_t[:, 2], q), abs=0.2)
    # in view the true t keeps its range's error; at scale 0 the oracle is exact even out of view
    assert abs(noise(true_t, np.eye(3), 0.4)[0][2] - 9.0) < 3.0
    t0, _, _ = ProfileNoise(prof, 0.0, np.random.default_rng(2))(true_t, np.eye(3), 0.0)
    assert np.array_equal(t0, true_t)


def test_sampled_errors_reproduce_the_measured_ones_bin_by_bin():
    ps, pred, neg = _measured()
    prof = make_profile(pred, ps, neg, source="synthetic")
    noise = ProfileNoise(prof, 1.0, np.random.default_rng(1))
    # v* in (0.25, 0.5]: v errors ~ N(0.1, 0.05); out of view (v* = 0): the negatives' v
    inside = [noise(np.array([0.0, 0.0, 3.0]), np.eye(3), 0.4)[2] - 0.4 for _ in range(5000)]
    truth = pred["v"][(ps.v > 0.25) & (ps.v <= 0.5)] - ps.v[(ps.v > 0.25) & (ps.v <= 0.5)]
    for q in (0.1, 0.5, 0.9):
        assert np.quantile(inside, q) == pytest.approx(np.quantile(truth, q), abs=0.01)
    out = [noise(np.array([0.0, 0.0, 3.0]), np.eye(3), 0.0)[2] for _ in range(5000)]
    for q in (0.5, 0.9, 0.99):
        assert np.quantile(out, q) == pytest.approx(np.quantile(neg, q), abs=0.015)
    # translation errors of the 2-4 m bin, per component, and the rotation angle
    far = (np.linalg.norm(ps.t, axis=1) >= 2) & (np.linalg.norm(ps.t, axis=1) < 4)
    draws = [noise(np.array([0.0, 0.0, 3.0]), np.eye(3), 0.4) for _ in range(5000)]
    ex = np.array([d[0][0] for d in draws])
    ez = np.array([d[0][2] - 3.0 for d in draws])
    ang = np.degrees(np.array([math.acos(np.clip((np.trace(d[1]) - 1) / 2, -1, 1)) for d in draws]))
    for q in (0.1, 0.5, 0.9):
        assert np.quantile(ex, q) == pytest.approx(np.quantile((pred["t"] - ps.t)[far, 0], q), abs=0.03)
        assert np.quantile(ez, q) == pytest.approx(np.quantile((pred["t"] - ps.t)[far, 2], q), abs=0.05)
        assert np.quantile(ang, q) == pytest.approx(30 * q, abs=1.0)


def test_the_scale_goes_from_the_oracle_to_twice_the_errors():
    ps, pred, neg = _measured()
    prof = make_profile(pred, ps, neg)
    t0, R0 = np.array([0.3, 0.0, 2.5]), np.eye(3)
    zero = ProfileNoise(prof, 0.0, np.random.default_rng(0))
    for _ in range(20):
        t, R, v = zero(t0, R0, 0.4)
        assert np.array_equal(t, t0) and np.allclose(R, R0) and v == 0.4
    one = [ProfileNoise(prof, 1.0, np.random.default_rng(3))(t0, R0, 0.4)[0][2] - 2.5 for _ in range(1)]
    a = ProfileNoise(prof, 1.0, np.random.default_rng(3))
    b = ProfileNoise(prof, 2.0, np.random.default_rng(3))
    for _ in range(50):  # the same draws, doubled
        ta, _, va = a(t0, R0, 0.4)
        tb, _, vb = b(t0, R0, 0.4)
        assert tb - t0 == pytest.approx(2 * (ta - t0)) and vb - 0.4 == pytest.approx(min(2 * (va - 0.4), 0.6))
    assert one


def test_eval_rpev_writes_a_profile_and_runs_refuse_a_bad_one(tmp_path, capsys):
    from tests.test_pairs import SCENES

    out = tmp_path / "prof.json"
    code, so, err = call(
        capsys,
        "eval",
        "rpev",
        "--predictor",
        "constant",
        "--scenes",
        ",".join(SCENES),
        "--pairs",
        "20",
        "--goals",
        "3",
        "--profile-out",
        out,
        "--json",
    )
    assert code == 0, err
    prof = read_profile(out)
    assert sum(prof["v_error_pairs"]) == 20 and prof["negatives_pairs"] == 10
    assert len(prof["negatives_t_xz"]) == 10
    assert len(prof["quantiles"]) == len(prof["v_error"][0] or prof["quantiles"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"version": 99}))
    with pytest.raises(ProfileError, match="is not a noise profile"):
        read_profile(bad)
    code, _, err = call(
        capsys,
        "run",
        "--episodes",
        "1",
        "--perception",
        "oracle",
        "--mapper",
        "gt",
        "--pose",
        "gt",
        "--set",
        f"agent.oracle.profile={bad}",
        "--out",
        tmp_path / "r",
    )
    assert_one_line_error(code, err, "is not a noise profile")
    assert not (tmp_path / "r" / "episodes.jsonl").exists()


def test_the_oracle_draws_once_per_view_so_errors_do_not_average_away(monkeypatch):
    """The profile's errors are a function of the view (``profile_view_m`` / ``profile_view_deg``): looking
    again from the same cell and heading gives the same reading, another view a fresh draw; 0 draws every
    step."""
    import ans_debit.agent.noise_profile as N
    from ans_debit.agent.components import OraclePerception
    from ans_debit.agent.config import OraclePerceptionConfig
    from mapping.frames import Pose2D

    ps, pred, neg = _measured(n=600)
    prof = make_profile(pred, ps, neg)
    monkeypatch.setattr(N, "read_profile", lambda path: prof)

    class Privileged:
        pose = Pose2D(x=1.2, z=0.0, yaw=-0.7)

        def true_pose(self):
            return self.pose

        def goal_labels(self):
            return SimpleNamespace(t=np.array([0.2, 0.0, 2.5]), R=np.eye(3), v=0.4)

    def perception(view_m):
        return OraclePerception(
            OraclePerceptionConfig(profile="p", profile_view_m=view_m), Privileged(), np.random.default_rng(0)
        )

    per = perception(0.5)
    a, b = per({}), per({})
    assert a.v == b.v and np.array_equal(a.t, b.t)  # the same view, the same errors
    Privileged.pose = Pose2D(x=1.3, z=0.0, yaw=-0.7)  # 10 cm on, the same 0.5 m cell
    assert per({}).v == a.v
    Privileged.pose = Pose2D(x=2.2, z=0.0, yaw=-0.7)  # another cell: one fresh draw, kept
    others = {per({}).v for _ in range(3)}
    assert len(others) == 1 and others != {a.v}
    Privileged.pose = Pose2D(x=1.2, z=0.0, yaw=-0.7 + math.radians(45.0))  # the same place, another heading
    assert per({}).v != a.v
    free = perception(0.0)  # independent: every step a new draw
    assert len({free({}).v for _ in range(10)}) > 5
