"""eval scaling: the power-law trend by hand, snapshots scored once and in step order, the figure, errors."""

import json
import math

import numpy as np
import pytest
import torch

from ans_debit.training import scaling
from tests.test_rundir import assert_one_line_error, call


def test_power_law_fit_recovers_exact_data_and_refuses_too_few_points():
    s = np.array([300.0, 900.0, 1800.0, 3600.0])
    c, alpha = scaling.fit_power_law(s, 2.0 * s**-0.3)
    assert c == pytest.approx(2.0) and alpha == pytest.approx(0.3)
    assert scaling.fit_power_law([300.0], [0.5]) is None
    assert scaling.fit_power_law([300.0, 600.0], [0.5, 0.0]) is None  # a zero error has no log
    # the trend of F1 = 1 - 0.8 s^-0.25, from the second snapshot on (the first, in warm-up, is off the trend)
    rows = [{"train_seconds": 10.0, "switch_f1_0.5": 0.0}] + [
        {"train_seconds": float(t), "switch_f1_0.5": 1 - 0.8 * t**-0.25} for t in (100, 400, 1600)
    ]
    tr = scaling.trends(rows)["switch_f1_0.5"]
    assert tr["alpha"] == pytest.approx(0.25) and tr["at_8h"] == pytest.approx(1 - 0.8 * (8 * 3600) ** -0.25)
    assert scaling.trends(rows)["vis_mae"] is None  # not measured


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """A run directory with three snapshots of a tiny model and a small pair set with negatives."""
    import os

    from ans_debit.training.pairs import PoolConfig, build_pools, negatives_from_pools, pairs_from_pools, write_pair_set
    from perception.checkpoints import save
    from perception.config import variant
    from perception.model import Binocular

    root = tmp_path_factory.mktemp("scaling")
    old = os.environ.get("ANS_DEBIT_CACHE")
    os.environ["ANS_DEBIT_CACHE"] = str(root / "cache")
    try:
        pools = build_pools(["procedural:v1/10000"], PoolConfig(goals=2), seed=0)
    finally:
        if old is None:
            os.environ.pop("ANS_DEBIT_CACHE")
        else:
            os.environ["ANS_DEBIT_CACHE"] = old
    ps, names = pairs_from_pools(pools, 12, 0)
    write_pair_set(root / "pairs", ps, names, {"seed": 0}, negatives_from_pools(pools, 6, 0))
    run = root / "run"
    (run / "snapshots").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    for k, step in enumerate((20, 10, 30)):  # written out of order: scored in step order
        torch.manual_seed(k)
        m = Binocular(variant("debit-p", rpev_head="pooled"))
        meta = {"steps": step, "pairs_seen": 16 * step, "train_seconds": 2.0 * step}
        save(m, run / "snapshots" / f"step-{step:07d}.safetensors", meta)
    return root, run


def test_snapshots_are_scored_once_each_in_step_order(scored, monkeypatch):
    from ans_debit.training import predictors
    from ans_debit.training.pairs import read_pair_set

    root, run = scored
    rows = scaling.score_run(run, root / "pairs")
    assert [r["step"] for r in rows] == [10, 20, 30] and [r["train_seconds"] for r in rows] == [20.0, 40.0, 60.0]
    assert all(r["pairs_seen"] == 16 * r["step"] for r in rows)
    ps, _ = read_pair_set(root / "pairs")
    for r in rows:
        p, rec = r["switch_p_0.5"], r["switch_r_0.5"]
        assert r["switch_f1_0.5"] == (None if not p or not rec else pytest.approx(2 * p * rec / (p + rec)))
        assert 0 <= r["negatives_fp_0.5"] <= 1 and 0 <= r["vis_mae"] <= 1
    # the reference for one row: the model's v on the pairs, scored by hand
    from perception.checkpoints import load
    from perception.model import Binocular

    m = load(run / "snapshots" / "step-0000010.safetensors").eval()
    with torch.no_grad():
        v = m.rpev(Binocular.preprocess(torch.from_numpy(ps.obs)), Binocular.preprocess(torch.from_numpy(ps.goal))).v
    assert rows[0]["vis_mae"] == pytest.approx(float(np.abs(v.numpy() - ps.v).mean()), abs=1e-4)
    assert rows[0]["vis_acc"] == pytest.approx(100 * float((np.abs(v.numpy() - ps.v) <= 0.05).mean()))
    # scored again: nothing is predicted again, and the cache holds one line per snapshot
    calls = []
    monkeypatch.setattr(predictors, "predict_checkpoint", lambda *a, **k: calls.append(1))
    assert scaling.score_run(run, root / "pairs") == rows and calls == []
    assert len((run / "snapshots" / "scores.jsonl").read_text().splitlines()) == 3
    # fewer points: spread in log steps (10, 20, 30 -> 10 and 30), the last always kept
    snaps = scaling.snapshots(run)
    assert [p.name for p in scaling.thin(snaps, 2)] == ["step-0000010.safetensors", "step-0000030.safetensors"]
    assert scaling.thin(snaps, 1) == snaps[-1:] and scaling.thin(snaps, None) == snaps


def test_eval_scaling_draws_the_figure_and_refuses_what_is_not_a_run(scored, capsys, tmp_path):
    root, run = scored
    png = tmp_path / "curves.png"
    code, so, err = call(
        capsys, "eval", "scaling", f"tiny={run}", "--pairs-dir", root / "pairs", "--out", png, "--json"
    )
    assert code == 0, err
    doc = json.loads(so)
    assert list(doc["curves"]) == ["tiny"] and len(doc["curves"]["tiny"]) == 3
    assert set(doc["trends"]["tiny"]) == set(scaling.FITTED)
    assert png.read_bytes()[:4] == b"\x89PNG"
    code, _, err = call(capsys, "eval", "scaling", tmp_path, "--pairs-dir", root / "pairs")
    assert_one_line_error(code, err, "is not a training run directory")
    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "config.json").write_text("{}")
    code, _, err = call(capsys, "eval", "scaling", tmp_path / "bare", "--pairs-dir", root / "pairs")
    assert_one_line_error(code, err, "has no snapshots yet")
    code, _, err = call(capsys, "eval", "scaling", run, "--pairs-dir", tmp_path)
    assert_one_line_error(code, err, "is not a pair set")
    assert math.isfinite(doc["curves"]["tiny"][0]["vis_mae"])


def test_a_run_from_a_shipped_checkpoint_continues_its_curve(scored, tmp_path):
    import shutil

    from perception.checkpoints import save
    from perception.config import variant
    from perception.model import Binocular

    root, run = scored
    shipped = tmp_path / "enc.safetensors"
    save(
        Binocular(variant("debit-p", rpev_head="pooled")),
        shipped,
        {"card": {"total_train_seconds": 100.0, "total_pairs_seen": 500}},
    )
    more = tmp_path / "more"
    (more / "snapshots").mkdir(parents=True)
    (more / "config.json").write_text(json.dumps({"train": {"init": str(shipped)}}))
    for f in ("step-0000010.safetensors", "step-0000010.json"):
        shutil.copy(run / "snapshots" / f, more / "snapshots" / f)
    (row,) = scaling.score_run(more, root / "pairs")
    assert row["train_seconds_total"] == 100.0 + 20.0 and row["pairs_seen_total"] == 500 + 160
    # from a run directory: that run's own seconds and pairs, and what it started from
    (tmp_path / "next" / "snapshots").mkdir(parents=True)
    (tmp_path / "next" / "config.json").write_text(
        json.dumps({"train": {"init": str(more / "snapshots" / "step-0000010.safetensors")}})
    )
    assert scaling.spent_before(tmp_path / "next") == (100.0 + 20.0, 500 + 160)
    assert scaling.spent_before(run) == (0.0, 0)
