"""Pair sets and the RPEV metrics: reproducible pools, labels that agree with the simulator, the
metrics against hand-worked values, the predictors without training, and the eval / pairs commands."""

import json
import math

import numpy as np
import pytest

from ans_debit.training.pairs import PARTS, PoolConfig, build_pools, load_pool, pairs_from_pools, read_pair_set
from perception.rpev_metrics import evaluate, rotation_error_deg, rpev_scores, switch_scores
from tests.test_rundir import call

SCENES = ["procedural:v1/10000", "procedural:v1/10001"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    import os

    d = tmp_path_factory.mktemp("cache")
    old = os.environ.get("ANS_DEBIT_CACHE")
    os.environ["ANS_DEBIT_CACHE"] = str(d)
    yield d
    if old is None:
        os.environ.pop("ANS_DEBIT_CACHE")
    else:
        os.environ["ANS_DEBIT_CACHE"] = old


@pytest.fixture(scope="module")
def pools(cache):
    return build_pools(SCENES, PoolConfig(goals=3), seed=0)


def test_pools_follow_the_recipe(pools, apartment):
    p = pools["procedural:v1/10000"]
    goals = np.nonzero(p.part < 0)[0]
    assert len(goals) == 3 and (p.goal[goals] == goals).all() and (p.geodesic[goals] == 0).all()
    views = np.nonzero(p.part >= 0)[0]
    for i in views:  # each view lies in its part of the path
        lo, hi = PARTS[p.part[i]]
        assert (lo <= p.geodesic[i] <= hi) if p.part[i] == 0 else (lo < p.geodesic[i] <= hi)
        x, z = p.T[i][0, 3], p.T[i][2, 3]
        assert apartment.navgrid.is_navigable(x, z)
        assert math.isclose(p.T[i][1, 3], apartment.navgrid.floor_y + 1.25, abs_tol=1e-6)
    assert set(p.part[views].tolist()) == {0, 1, 2, 3, 4} and p.rgb.dtype == np.uint8
    # the stored depth is the render's
    from ans_debit.sim.render import Renderer

    f = Renderer(apartment).render_T(p.T[views[0]])
    assert np.array_equal(f.depth, p.depth[views[0]]) and np.array_equal(f.rgb, p.rgb[views[0]])


def test_pools_are_cached_by_config_and_seed_and_do_not_depend_on_workers(
    pools, cache, apartment, tmp_path, monkeypatch
):
    cfg = PoolConfig(goals=3)
    files = list(cache.rglob("*.npz"))
    assert len(files) == 2
    monkeypatch.setenv("ANS_DEBIT_CACHE", str(tmp_path))  # rendered again, by two worker processes
    again = build_pools(SCENES, cfg, seed=0, workers=2)
    assert len(list(tmp_path.rglob("*.npz"))) == 2
    for s in SCENES:
        for a, b in zip(again[s], pools[s]):
            assert np.array_equal(a, b)
    monkeypatch.setenv("ANS_DEBIT_CACHE", str(cache))
    other = load_pool(apartment, PoolConfig(goals=2), 0)
    assert len(list(cache.rglob("*.npz"))) == 3 and (other.part < 0).sum() == 2


def test_pair_labels_agree_with_the_simulator(pools):
    from ans_debit.sim.labels import relative_pose, visibility

    ps, scenes = pairs_from_pools(pools, 20, seed=1)
    assert scenes == SCENES and len(ps.v) == 20 and set(ps.scene.tolist()) == {0, 1}
    p = pools[SCENES[int(ps.scene[0])]]
    i = int(np.nonzero((p.rgb == ps.obs[0]).all(axis=(1, 2, 3)))[0][0])
    g = int(p.goal[i])
    rp = relative_pose(p.T[i], p.T[g])
    assert np.allclose(ps.t[0], rp.t, atol=1e-5) and np.allclose(ps.R[0], rp.R, atol=1e-5)
    assert ps.v[0] == pytest.approx(visibility(p.depth[g], 90.0, p.T[g], p.depth[i], 90.0, p.T[i]).v)
    again, _ = pairs_from_pools(pools, 20, seed=1)
    assert all(np.array_equal(a, b) for a, b in zip(again, ps))
    other, _ = pairs_from_pools(pools, 20, seed=2)
    assert not np.array_equal(other.v, ps.v)
    with pytest.raises(ValueError, match="ask for at most"):
        pairs_from_pools(pools, 10_000, seed=0)


# ------------------------------------------------------------------------------------------ metrics
def _rot_y(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def test_same_apartment_negatives_see_nothing_of_each_other(pools):
    from ans_debit.training.pairs import negatives_from_pools

    neg = negatives_from_pools(pools, 20, seed=0)
    assert len(neg.v) == 20 and (neg.v == 0).all() and (neg.part == -1).all()
    assert sorted(np.bincount(neg.scene).tolist()) == [10, 10]  # spread over the scenes
    again = negatives_from_pools(pools, 20, seed=0)
    assert np.array_equal(neg.obs, again.obs) and np.array_equal(neg.goal, again.goal)
    # reference: find each pair back in its pool and label it both ways with ViewPool.label
    for k in range(len(neg.v)):
        p = pools[SCENES[neg.scene[k]]]
        i = int(np.nonzero((p.rgb == neg.obs[k]).all(axis=(1, 2, 3)))[0][0])
        g = int(np.nonzero((p.rgb == neg.goal[k]).all(axis=(1, 2, 3)))[0][0])
        assert p.part[i] >= 0 and p.part[g] < 0 and p.goal[i] != g  # a view and another path's goal
        assert p.label(i, g)[2] == 0.0 and p.label(g, i)[2] == 0.0
        np.testing.assert_allclose(neg.t[k], p.label(i, g)[0], atol=1e-5)
    # asking for more than exist gives what exists, each once
    many = negatives_from_pools(pools, 10_000, seed=0)
    keys = {(int(s), o.tobytes(), q.tobytes()) for s, o, q in zip(many.scene, many.obs, many.goal)}
    assert 20 < len(many.v) == len(keys)


def test_rpev_scores_by_hand():
    R0 = np.eye(3)
    t_true = np.array([[0, 0, 2.0], [1, 0, 1.0], [0, 0, 3.0], [0, 0, 1.0]])
    R_true = np.stack([R0, R0, R0, R0])
    v_true = np.array([0.8, 0.5, 0.05, 0.3])
    t_pred = t_true + np.array([[0.5, 0, 0], [1.5, 0, 0], [0, 0, 0], [0, 0, 2.5]])  # errors 0.5, 1.5, 0, 2.5
    R_pred = np.stack([_rot_y(5), _rot_y(15), R0, R0])  # 5, 15, 0, 0 deg
    v_pred = np.array([0.82, 0.7, 0.0, 0.3])
    s = rpev_scores(t_pred, R_pred, v_pred, t_true, R_true, v_true, tau=0.1)
    assert s["pairs"] == 4 and s["pose_pairs"] == 3  # the third is below tau
    assert s["pose_acc_1m10deg"] == pytest.approx(100 / 3) and s["pose_acc_2m20deg"] == pytest.approx(200 / 3)
    assert s["vis_acc"] == 75.0 and s["vis_mae"] == pytest.approx((0.02 + 0.2 + 0.05 + 0.0) / 4)
    sw = s["switch"]["0.5"]  # predicted > 0.5: pairs 0, 1; true > 0.5: pair 0
    assert (sw["tp"], sw["fp"], sw["fn"]) == (1, 1, 0) and sw["precision"] == 0.5 and sw["recall"] == 1.0
    assert rotation_error_deg(R_pred, R_true) == pytest.approx([5, 15, 0, 0], abs=1e-6)
    empty = rpev_scores(t_pred[:0], R_pred[:0], v_pred[:0], t_true[:0], R_true[:0], v_true[:0])
    assert empty["pose_acc_1m10deg"] is None and empty["vis_acc"] is None and empty["vis_mae"] is None
    assert switch_scores(np.array([0.0]), np.array([0.0]))["0.5"] == {
        "precision": None,
        "recall": None,
        "tp": 0,
        "fp": 0,
        "fn": 0,
    }


def test_range_scores_by_hand():
    from perception.rpev_metrics import range_scores

    # true ranges 0.5, 1.5, 1.5, 2.5, 4, 6 m (along x, z); the third is below tau and does not count
    t_true = np.array([[0, 0, 0.5], [0, 0, 1.5], [0, 0, 1.5], [1.5, 0, 2.0], [0, 0, 4.0], [0, 0, 6.0]])
    v_true = np.array([0.5, 0.5, 0.05, 0.5, 0.5, 0.5])
    t_pred = t_true * np.array([1.0, 0.8, 3.0, 0.6, 0.5, 1.0])[:, None]  # a detector that shortens far goals
    s = range_scores(t_pred, t_true, v_true, tau=0.1)
    assert list(s) == ["0-1m", "1-2m", "2-3m", "3-5m", ">=5m"]
    assert [b["pairs"] for b in s.values()] == [1, 1, 1, 1, 1]
    assert s["1-2m"]["median_true_m"] == pytest.approx(1.5) and s["1-2m"]["median_pred_m"] == pytest.approx(1.2)
    assert s["2-3m"]["range_bias_m"] == pytest.approx(1.5 - 2.5) and s["3-5m"]["range_bias_m"] == pytest.approx(-2.0)
    assert s["0-1m"]["range_bias_m"] == 0.0 and s[">=5m"]["range_bias_m"] == 0.0
    none = range_scores(t_pred, t_true, np.zeros(6), tau=0.1)
    assert all(b["pairs"] == 0 and b["range_bias_m"] is None for b in none.values())


def test_evaluate_groups_by_part():
    n = 5
    labels = {"t": np.zeros((n, 3)), "R": np.stack([np.eye(3)] * n), "v": np.full(n, 0.5)}
    pred = {"t": np.zeros((n, 3)), "R": np.stack([np.eye(3)] * n), "v": np.array([0.5, 0.5, 0.0, 0.5, 0.5])}
    res = evaluate(pred, labels, np.array([0, 0, 1, 4, 4]), ("a", "b", "c", "d", "e"))
    assert res["pose_acc_1m10deg"] == 100.0 and res["vis_acc"] == 80.0
    assert res["by_part"]["b"]["vis_acc"] == 0.0 and res["by_part"]["c"]["pairs"] == 0
    assert res["by_part"]["e"]["pairs"] == 2 and res["by_part"]["c"]["vis_mae"] is None
    assert res["by_range"]["0-1m"]["pairs"] == 5 and res["by_range"]["0-1m"]["range_bias_m"] == 0.0


# ------------------------------------------------------------------------------------------ commands
def test_pairs_make_and_eval_oracle_and_constant(tmp_path, capsys, cache):
    out = tmp_path / "pairs"
    code, so, err = call(
        capsys, "pairs", "make", "--scenes", ",".join(SCENES), "--pairs", "30", "--goals", "3", "--out", out
    )
    assert code == 0, err
    made = json.loads(so)
    assert made["pairs"] == 30 and sum(made["per_part"].values()) == 30
    assert (out / "pairs.png").read_bytes()[:4] == b"\x89PNG"
    ps, meta = read_pair_set(out)
    assert meta["sha256"] == made["sha256"] and len(ps.v) == 30
    code, so, err = call(
        capsys, "eval", "rpev", "--predictor", "oracle", "--pairs-dir", out, "--json", "--out", tmp_path / "ev"
    )
    res = json.loads(so)
    assert code == 0 and res["pose_acc_1m10deg"] == 100.0 and res["vis_acc"] == 100.0 and res["vis_mae"] == 0.0
    assert res["pairs"] == 30 and set(res["by_part"]) == {"<=1m", "1-1.5m", "1.5-2m", "2-4m", ">4m"}
    assert all(s["precision"] in (None, 1.0) for s in res["switch"].values())
    assert (tmp_path / "ev" / "rpev-oracle.png").exists() and res["sees_depth"] is True
    # the same-apartment negatives (half as many as the pairs by default): the oracle never switches on them,
    # the constant predictor (the train pairs' mean v, about 0.2) switches on all of them below that and on
    # none above
    neg = res["same_apartment_negatives"]
    assert neg["pairs"] == 15 == made["same_apartment_negatives"] and neg["v_mean"] == 0.0
    assert set(neg["false_positive_rate"].values()) == {0.0}
    code, so, err = call(capsys, "eval", "rpev", "--predictor", "constant", "--pairs-dir", out, "--json")
    const = json.loads(so)["same_apartment_negatives"]
    rates = [const["false_positive_rate"][f"{T:.1f}"] for T in (0.1, 0.5, 0.9)]
    assert 0.1 < const["v_mean"] < 0.5 and rates == [1.0, 0.0, 0.0], const
    again = call(capsys, "pairs", "make", "--scenes", ",".join(SCENES), "--pairs", "30", "--goals", "3", "--out", out)
    assert again[0] == 2 and "already exists" in again[2]
    # no predictor, no checkpoint: the shipped encoder, as if named
    from perception.checkpoints import SHIPPED

    code, so, err = call(capsys, "eval", "rpev", "--pairs-dir", out, "--json")
    assert code == 0, err
    shipped = json.loads(so)
    assert shipped["predictor"] == "debit" and shipped["checkpoint"] == str(SHIPPED)
    code, so, err = call(capsys, "eval", "rpev", "--pairs-dir", out, "--checkpoint", SHIPPED, "--json")
    assert code == 0 and json.loads(so) == shipped
    code, _, err = call(capsys, "eval", "rpev", "--pairs-dir", out, "--checkpoint", SHIPPED, "--predictor", "oracle")
    assert code == 2 and "not both" in err


def test_object_goal_views_are_instance_imagenav_goals(cache, apartment):
    """goal_camera=object: each goal view is aimed at a piece of furniture from 1.0-2.5 m (its centre ray
    meets the object, cast independently here), with an Instance-ImageNav FOV and height; mixed draws both
    kinds; an unknown kind is refused."""
    from ans_debit.sim.episodes import INSTANCE_CATEGORIES
    from ans_debit.sim.render import Renderer
    from ans_debit.training.pairs import render_pool

    p = render_pool(apartment, PoolConfig(goals=4, goal_camera="object"), seed=1)
    r = Renderer(apartment)
    goals = np.nonzero(p.part < 0)[0]
    assert len(goals) == 4
    for g in goals:
        T = p.T[g]
        assert 40.0 <= p.hfov[g] <= 90.0 and 0.8 <= T[1, 3] - apartment.navgrid.floor_y <= 1.6
        hit = r.cast(T[None, :3, 3], (T[:3, :3] @ np.array([0.0, 0.0, 1.0]))[None])
        pid = int(hit["primitive_ids"][0])
        assert apartment.tri_object[pid] >= 0  # the centre ray meets an object, not a wall
        obj = apartment.objects[int(apartment.tri_object[pid])]
        assert obj.category in INSTANCE_CATEGORIES
        d = math.hypot(T[0, 3] - obj.center[0], T[2, 3] - obj.center[2])
        assert 1.0 - 1e-6 <= d <= 2.5 + 1e-6
    m = render_pool(apartment, PoolConfig(goals=6, goal_camera="mixed"), seed=0)
    hf = m.hfov[m.part < 0]
    assert (hf == 90.0).any() and (hf != 90.0).any()
    with pytest.raises(ValueError, match="goal_camera"):
        render_pool(apartment, PoolConfig(goals=1, goal_camera="fisheye"), seed=0)


def test_pairs_make_scenes_take_procedural_ranges_in_order():
    from argparse import Namespace

    from ans_debit.base.errors import UserError
    from ans_debit.cli.pairs import _scene_list

    def scenes(text):
        return _scene_list(Namespace(scenes=text, split="val", max_scenes=14))

    assert scenes("procedural:v4/7-9, tests/data/willow.yaml,procedural:v1/3") == [
        "procedural:v4/7",
        "procedural:v4/8",
        "procedural:v4/9",
        "tests/data/willow.yaml",
        "procedural:v1/3",
    ]
    assert scenes("room.glb") == ["room.glb"]  # files are resolved later (with --scenes-dir)
    bad_ones = (("procedural:v9/1-2", "version of v1"), ("procedural:v1/5-3", "first>-<last>"), (" , ", "no scene"))
    for bad, why in bad_ones:
        with pytest.raises(UserError, match=why):
            scenes(bad)
