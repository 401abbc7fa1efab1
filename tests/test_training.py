"""Training: the losses by hand, the schedule, exact resume, and two processes under torchrun agreeing."""

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.config import variant
from perception.model import Binocular, RPEVOut
from perception.train import (
    TrainConfig,
    croco_loss,
    get_lr,
    load_state,
    make_optimizer,
    patchify,
    rpev_loss,
    save_state,
    train_step,
)

ROOT = Path(__file__).resolve().parents[1]


def test_patchify_by_hand():
    img = torch.arange(2 * 3 * 32 * 32, dtype=torch.float32).reshape(2, 3, 32, 32)
    p = patchify(img, 16)
    assert p.shape == (2, 4, 16 * 16 * 3)
    # patch 1 is row 0, column 1; within it pixel (row 2, col 5), channel 1
    assert p[1, 1, (2 * 16 + 5) * 3 + 1] == img[1, 1, 2, 16 + 5]


def test_croco_loss_counts_masked_patches_only_with_per_patch_normalised_targets():
    torch.manual_seed(0)
    img = torch.randn(1, 3, 32, 32)
    target = patchify(img, 16)
    norm = (target - target.mean(-1, keepdim=True)) / (target.var(-1, keepdim=True) + 1e-6) ** 0.5
    keep = torch.tensor([[True, False, True, False]])
    assert croco_loss(norm.clone(), img, keep) < 1e-10
    pred = norm.clone()
    pred[0, 0] += 5.0  # a kept patch: not counted
    assert croco_loss(pred, img, keep) < 1e-10
    pred[0, 1] += 1.0  # a masked one: mean over its pixels (1) over two masked patches
    assert croco_loss(pred, img, keep) == pytest.approx(0.5)
    flat = norm * 0 + norm.mean()  # the targets are per-patch normalised: scaling or shifting the image is moot
    assert float(croco_loss(flat, img * 7 + 3, keep)) == pytest.approx(float(croco_loss(flat, img, keep)), rel=1e-4)


def test_rpev_loss_by_hand():
    eye = torch.eye(3).expand(2, 3, 3)
    out = RPEVOut(t=torch.tensor([[1.0, 0, 0], [0, 0, 0]]), R=eye, v=torch.tensor([0.5, 0.3]), R_raw=eye * 1.1)
    total, parts = rpev_loss(out, torch.zeros(2, 3), eye, torch.tensor([0.9, 0.05]), tau=0.1, rot_reg=0.01)
    # v: (0.4 + 0.25) / 2; t only for the first pair (v* > tau): 1 / 2; R: 0; regulariser: 3 * 0.01^... per pair
    assert parts["v"] == pytest.approx(0.325) and parts["t"] == pytest.approx(0.5) and parts["R"] == 0.0
    assert parts["reg"] == pytest.approx(3 * 0.1**2, rel=1e-5)
    assert float(total) == pytest.approx(0.325 + 0.5 + 0.01 * 0.03, rel=1e-5)


def test_learning_rate_schedule():
    cfg = TrainConfig(lr=1e-3, min_lr=1e-5, warmup_steps=10, steps=110)
    assert get_lr(0, cfg) == pytest.approx(1e-4) and get_lr(9, cfg) == pytest.approx(1e-3)
    assert get_lr(10, cfg) == pytest.approx(1e-3) and get_lr(110, cfg) == pytest.approx(1e-5)
    assert get_lr(60, cfg) == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5))
    with pytest.raises(ValueError, match="mask_ratio"):
        TrainConfig(mask_ratio=1.0).check()


def test_range_weights_against_counting_by_hand():
    from perception.train import range_weights

    # true ranges: 0.5, 0.7, 0.9 (bin 0-1 m), 1.5 (1-2 m), 4.0 (3-5 m); one more at 2.5 m below tau
    d = torch.tensor([0.5, 0.7, 0.9, 1.5, 4.0, 2.5])
    t = torch.stack([torch.zeros(6), torch.zeros(6), d], -1)
    v = torch.tensor([0.5, 0.5, 0.5, 0.5, 0.5, 0.05])
    w = range_weights(t, v, tau=0.1, share=1.0)
    # fully balanced: three non-empty bins of a third each; bin 0 holds 3 of the 5 gated pairs
    ref = [(1 / 3) / (3 / 5)] * 3 + [(1 / 3) / (1 / 5)] * 2 + [1.0]
    assert w.tolist() == pytest.approx(ref)
    assert float(w[:5].mean()) == pytest.approx(1.0)
    half = range_weights(t, v, tau=0.1, share=0.5)
    assert half[0] == pytest.approx((0.5 * 3 / 5 + 0.5 / 3) / (3 / 5)) and float(half[:5].mean()) == pytest.approx(1.0)
    assert range_weights(t, v, 0.1, 0.0).tolist() == [1.0] * 6
    assert range_weights(t, torch.zeros(6), 0.1, 1.0).tolist() == [1.0] * 6
    # in the loss: the translation term of each gated pair is scaled by its weight
    eye = torch.eye(3).expand(6, 3, 3)
    err = torch.arange(1.0, 7.0)
    out = RPEVOut(t=t + err[:, None] * torch.tensor([1.0, 0, 0]), R=eye, v=v, R_raw=eye)
    _, plain = rpev_loss(out, t, eye, v, tau=0.1, rot_reg=0.0)
    _, bal = rpev_loss(out, t, eye, v, tau=0.1, rot_reg=0.0, balance_range=1.0)
    assert plain["t"] == pytest.approx(15 / 6) and bal["t"] == pytest.approx(float((w * err)[:5].sum()) / 6)
    assert bal["t"] != pytest.approx(plain["t"])
    with pytest.raises(ValueError, match="balance_range"):
        TrainConfig(balance_range=1.5).check()


def test_a_run_from_before_a_setting_existed_resumes_with_its_old_default_only():
    from dataclasses import asdict

    from ans_debit.training.encoder import DataConfig
    from ans_debit.training.lineage import resume_difference

    now = json.loads(json.dumps({"train": asdict(TrainConfig(task="rpev")), "data": asdict(DataConfig())}))
    old = json.loads(json.dumps(now))
    del old["train"]["balance_range"]  # a config.json written before --balance-range existed
    assert resume_difference(old, now) is None
    changed = json.loads(json.dumps(now))
    changed["train"]["balance_range"] = 0.3
    assert resume_difference(old, changed) == ("train.balance_range", "<missing>", 0.3)
    changed = json.loads(json.dumps(now))
    changed["train"]["lr"] = 1.0
    assert resume_difference(old, changed)[0] == "train.lr"
    assert "balance_range" in now["train"]  # the caller's dict is left alone


def _batches(task, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    for _ in range(n):
        if task == "rpev":
            yield {
                "obs": torch.randn(4, 3, 112, 112, generator=g),
                "goal": torch.randn(4, 3, 112, 112, generator=g),
                "t": torch.randn(4, 3, generator=g),
                "R": torch.eye(3).expand(4, 3, 3).clone(),
                "v": torch.rand(4, generator=g),
            }
        else:
            keep = torch.zeros(4, 49, dtype=torch.bool)
            keep[:, ::9] = True
            yield {
                "img1": torch.randn(4, 3, 112, 112, generator=g),
                "img2": torch.randn(4, 3, 112, 112, generator=g),
                "keep": keep,
            }


@pytest.mark.trains
@pytest.mark.parametrize("task", ["rpev", "croco"])
def test_a_saved_state_continues_exactly_and_the_loss_goes_down(tmp_path, task):
    cfg = TrainConfig(task=task, steps=8, warmup_steps=2, lr=1e-3)
    batches = list(_batches(task, 8))

    def fresh():
        torch.manual_seed(0)
        m = Binocular(variant("debit-p", croco_head=task == "croco"))
        return m, make_optimizer(m, cfg)

    m1, o1 = fresh()
    losses = [train_step(m1, o1, b, k, cfg)["loss"] for k, b in enumerate(batches)]
    m2, o2 = fresh()
    for k in range(4):
        train_step(m2, o2, batches[k], k, cfg)
    save_state(tmp_path / "s.safetensors", m2, o2, 4)
    m3, o3 = fresh()
    assert load_state(tmp_path / "s.safetensors", m3, o3)["step"] == 4
    for k in range(4, 8):
        train_step(m3, o3, batches[k], k, cfg)
    for (k, a), b in zip(m1.state_dict().items(), m3.state_dict().values()):
        assert torch.equal(a, b), k
    assert all(math.isfinite(x) for x in losses)
    # and it learns: twelve steps on one batch fit that batch (RPEV at its default lr: 3e-4 diverges at first)
    fit_cfg = TrainConfig(task=task, steps=12, warmup_steps=2, lr=1e-4 if task == "rpev" else 1e-3)
    m4, _ = fresh()
    o4 = make_optimizer(m4, fit_cfg)
    fit = [train_step(m4, o4, batches[0], k, fit_cfg)["loss"] for k in range(12)]
    assert fit[-1] < (0.5 if task == "rpev" else 0.9) * fit[0], fit


def _train_cmd(out, *extra):
    return [
        sys.executable,
        "-m",
        "ans_debit.cli",
        "train",
        "rpev",
        "--variant",
        "debit-p",
        "--batch-size",
        "4",
        "--steps-per-chunk",
        "2",
        "--scenes-per-chunk",
        "1",
        "--goals",
        "2",
        "--val-scenes",
        "1",
        "--val-pairs",
        "12",
        "--eval-every",
        "2",
        "--ckpt-every",
        "1",
        "--workers",
        "1",
        "--threads",
        "1",
        "--out",
        str(out),
        "--json",
        *extra,
    ]


@pytest.mark.trains
def test_a_stopped_and_resumed_training_run_equals_an_uninterrupted_one(tmp_path):
    env = {**os.environ, "ANS_DEBIT_CACHE": str(tmp_path / "cache")}
    full = subprocess.run(
        _train_cmd(tmp_path / "full", "--steps", "4"), capture_output=True, text=True, env=env, cwd=ROOT, timeout=900
    )
    assert full.returncode == 0, full.stderr
    # stop the same 4-step run once its state holds step 2 or 3, with SIGTERM to its whole process group
    # (its rendering worker too, as a service manager or `kill -TERM -PGID` does), then resume it
    import signal
    import time

    p = subprocess.Popen(
        _train_cmd(tmp_path / "part", "--steps", "4"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
        start_new_session=True,
    )
    state = tmp_path / "part" / "state.safetensors.json"
    t = time.time()
    while time.time() - t < 600 and p.poll() is None:
        if state.exists() and json.loads(state.read_text())["step"] >= 2:
            break
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=120)  # multiprocessing.Pool hung here: its worker died holding a lock
    if p.returncode == 0:
        pytest.skip("the run finished before it could be stopped")
    assert p.returncode == 143 and "continue with --resume" in err and "Traceback" not in err, err
    assert 2 <= json.loads(state.read_text())["step"] < 4
    resumed = subprocess.run(
        _train_cmd(tmp_path / "part", "--steps", "4", "--resume"),
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=900,
    )
    assert resumed.returncode == 0, resumed.stderr
    a = (tmp_path / "full" / "model.safetensors").read_bytes()
    b = (tmp_path / "part" / "model.safetensors").read_bytes()
    assert a == b
    card = json.loads((tmp_path / "part" / "model.json").read_text())
    full_card = json.loads((tmp_path / "full" / "model.json").read_text())
    assert card["steps"] == 4 and card["pairs_seen"] == 16 and card["hardware"]["cores"] == os.cpu_count()
    assert 0 < card["train_seconds"] and 0 < full_card["train_seconds"]
    assert card["final_eval"] == full_card["final_eval"]
    cmds = (tmp_path / "part" / "commands.txt").read_text().splitlines()
    assert len(cmds) == 2 and cmds[0].startswith("ans-debit train rpev") and cmds[1] == cmds[0] + " --resume"
    log = (tmp_path / "part" / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in log[1:]] == [
        r.split(",")[0] for r in (tmp_path / "full" / "log.csv").read_text().splitlines()[1:]
    ]
    other = subprocess.run(
        _train_cmd(tmp_path / "part", "--steps", "5", "--resume"),
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=900,
    )
    assert other.returncode == 2 and "train.steps is 4 there, 5 now" in other.stderr


@pytest.mark.trains
def test_two_processes_under_torchrun_hold_the_same_weights(tmp_path):
    torchrun = str(Path(sys.executable).with_name("torchrun"))
    env = {**os.environ, "ANS_DEBIT_CACHE": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    cmd = [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "ans_debit.cli"] + _train_cmd(
        tmp_path / "ddp", "--steps", "2"
    )[3:]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    h = [(tmp_path / "ddp" / f"weights-rank{r}.sha256").read_text() for r in (0, 1)]
    assert h[0] == h[1] and len(h[0].strip()) == 64
    assert (tmp_path / "ddp" / "model.safetensors").exists()


@pytest.mark.trains
def test_export_records_every_stage_and_its_command_remakes_the_run(tmp_path, capsys):
    """CroCo run -> RPEV run from it -> export: the card holds both stages; the RPEV stage's command, run
    again, makes the same weights; float16 storage halves the file and barely moves the outputs."""
    import shlex

    from perception.checkpoints import load

    env = {**os.environ, "ANS_DEBIT_CACHE": str(tmp_path / "cache")}

    def run(cmd):
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
        return r

    croco = _train_cmd(tmp_path / "croco", "--steps", "2")
    croco[croco.index("rpev")] = "croco"
    assert run(croco).returncode == 0
    r = run(_train_cmd(tmp_path / "rpev", "--steps", "2", "--init", str(tmp_path / "croco")))
    assert r.returncode == 0, r.stderr
    cli = [sys.executable, "-m", "ans_debit.cli"]
    out = tmp_path / "ship" / "enc.safetensors"
    r = run([*cli, "train", "export", str(tmp_path / "rpev"), "--out", str(out), "--half"])
    assert r.returncode == 0, r.stderr
    card = json.loads(out.with_suffix(".json").read_text())["card"]
    assert [s["task"] for s in card["stages"]] == ["croco", "rpev"]
    assert card["total_pairs_seen"] == 2 * 2 * 4 and card["dtype"] == "float16"
    croco_stage, rpev_stage = card["stages"]
    assert croco_stage["init"] is None and rpev_stage["init"] == str(tmp_path / "croco")
    assert rpev_stage["commands_run"] and rpev_stage["hardware"]["torch"] == torch.__version__
    assert all(v < 0.05 for v in card["stored_vs_trained_max_abs_diff"].values())
    assert out.stat().st_size < 0.6 * (tmp_path / "rpev" / "model.safetensors").stat().st_size
    m = load(out)
    assert next(m.parameters()).dtype == torch.float32 and m.config.variant == "debit-p"
    # the recorded command makes the same run again
    argv = shlex.split(rpev_stage["command"])
    assert argv[:3] == ["ans-debit", "train", "rpev"]
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    r = run([*cli, *argv[1:]])
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "again" / "model.safetensors").read_bytes() == (
        tmp_path / "rpev" / "model.safetensors"
    ).read_bytes()
    # a later session continues from the shipped file (its run directories gone): the card keeps every stage
    r = run(_train_cmd(tmp_path / "more", "--steps", "2", "--init", str(out)))
    assert r.returncode == 0, r.stderr
    out2 = tmp_path / "ship" / "enc2.safetensors"
    r = run([*cli, "train", "export", str(tmp_path / "more"), "--out", str(out2)])
    assert r.returncode == 0, r.stderr
    card2 = json.loads(out2.with_suffix(".json").read_text())["card"]
    assert [s["task"] for s in card2["stages"]] == ["croco", "rpev", "rpev"]
    assert [s.get("from_card_of") for s in card2["stages"]] == [str(out), str(out), None]
    assert card2["stages"][2]["init_card"] == str(out) and card2["total_pairs_seen"] == 3 * 2 * 4
    rec = json.loads((tmp_path / "more" / "init.json").read_text())
    assert rec["card_stages"] == card["stages"] and card2["stages"][2]["init_sha256"] == rec["sha256"]
    # user mistakes: one line each (in this process: the CLI's own error path, without another start-up)
    from ans_debit.cli import main

    capsys.readouterr()
    for args, msg in (
        ([str(tmp_path / "again"), "--out", str(out)], "already exists"),
        ([str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.safetensors")], "not a finished training run"),
        ([str(tmp_path / "again"), "--out", str(tmp_path / "x.pt")], "must end in .safetensors"),
        ([str(tmp_path / "more"), "--out", str(tmp_path / "y.safetensors"), "--obstacle-threshold", "0.6"], "mapper's"),
    ):
        code, err = main(["train", "export", *args]), capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and msg in err and "Traceback" not in err, err


def test_merged_chunks_keep_every_pair_on_its_own_images():
    from ans_debit.training.encoder import merge_chunks

    rng = np.random.default_rng(0)
    chunks = []
    for n in (5, 3, 4):
        rgb = rng.integers(0, 255, (n, 2, 2, 3), dtype=np.uint8)
        a, b = rng.integers(0, n, 6), rng.integers(0, n, 6)
        chunks.append({"rgb": rgb, "a": a, "b": b, "labels": rng.random((6, 13)).astype(np.float32)})
    m = merge_chunks(chunks)
    assert len(m["rgb"]) == 12 and len(m["a"]) == 18
    k = 0
    for c in chunks:
        for i in range(6):
            assert np.array_equal(m["rgb"][m["a"][k]], c["rgb"][c["a"][i]])
            assert np.array_equal(m["rgb"][m["b"][k]], c["rgb"][c["b"][i]])
            assert np.array_equal(m["labels"][k], c["labels"][i])
            k += 1
    assert merge_chunks(chunks[:1]) is chunks[0]


def test_rpev_loss_adds_the_co_visibility_cross_entropy_by_hand():
    eye = torch.eye(3).expand(2, 3, 3)
    logits = torch.tensor([[0.0, 2.0], [-1.0, 0.0]])
    out = RPEVOut(t=torch.zeros(2, 3), R=eye, v=torch.tensor([0.9, 0.05]), R_raw=eye, covis=logits)
    labels = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    total, parts = rpev_loss(out, torch.zeros(2, 3), eye, torch.tensor([0.9, 0.05]), 0.1, 0.0, labels, 0.5)

    def bce(z, y):
        p = 1 / (1 + math.exp(-z))
        return -(y * math.log(p) + (1 - y) * math.log(1 - p))

    want = (bce(0, 1) + bce(2, 0) + bce(-1, 0) + bce(0, 1)) / 4
    assert parts["covis"] == pytest.approx(want, rel=1e-5)
    assert float(total) == pytest.approx(0.5 * want, rel=1e-5)  # every other term is 0 here
    _, plain = rpev_loss(out, torch.zeros(2, 3), eye, torch.tensor([0.9, 0.05]), 0.1, 0.0, labels, 0.0)
    assert "covis" not in plain
    with pytest.raises(ValueError, match="pooled head"):
        TrainConfig(covis_weight=1.0).check()


def test_balanced_batches_draw_the_bins_of_v_evenly():
    from ans_debit.training.encoder import balanced, make_batch

    rng = np.random.default_rng(0)
    v = np.concatenate([np.zeros(800), rng.uniform(0.01, 0.25, 150), rng.uniform(0.8, 1.0, 50)]).astype(np.float32)
    draws = np.concatenate([balanced(rng.integers(0, 1000, 64), v, 1.0, rng) for _ in range(300)])
    # three non-empty bins of five: each a third of the draws (uniform draws would give 80 / 15 / 5 %)
    share = [np.mean(v[draws] == 0), np.mean((v[draws] > 0) & (v[draws] <= 0.25)), np.mean(v[draws] > 0.75)]
    assert np.allclose(share, 1 / 3, atol=0.03), share
    idx = rng.integers(0, 1000, 16)
    half = balanced(idx, v, 0.5, rng)
    assert np.array_equal(half[8:], idx[8:]) and not np.array_equal(half[:8], idx[:8])
    assert np.array_equal(balanced(idx, v, 0.0, rng), idx)
    # inside make_batch: seeded by (seed, step), and the co-visibility columns come along
    chunk = {
        "rgb": rng.integers(0, 255, (10, 112, 112, 3), dtype=np.uint8),
        "a": rng.integers(0, 10, 1000),
        "b": rng.integers(0, 10, 1000),
        "labels": np.concatenate(
            [np.zeros((1000, 12)), v[:, None], rng.random((1000, 49)) > 0.5, rng.integers(-1, 49, (1000, 49))], 1
        ).astype(np.float32),
    }
    b1 = make_batch("rpev", chunk, 3, 0, 32, 0.9, 49, balance_v=1.0)
    b2 = make_batch("rpev", chunk, 3, 0, 32, 0.9, 49, balance_v=1.0)
    assert torch.equal(b1["v"], b2["v"]) and b1["covis"].shape == (32, 49) and b1["corr"].dtype == torch.int64
    assert set(b1["covis"].unique().tolist()) <= {0.0, 1.0} and int(b1["corr"].min()) >= -1
    assert float((b1["v"] > 0.75).float().mean()) > 0.15  # 5 % of the pairs, a third of the batch


def test_rpev_chunks_label_which_observation_patches_the_goal_image_sees():
    from dataclasses import asdict, replace

    from ans_debit.training.encoder import DataConfig, _chunk_job
    from ans_debit.training.pairs import PoolConfig

    data = replace(DataConfig(), scenes_per_chunk=1, pool=PoolConfig(goals=3))
    c = _chunk_job(("rpev", 0, 0, asdict(data)))
    lab = c["labels"]
    assert lab.shape == (len(c["a"]), 13 + 49 + 49) and set(np.unique(lab[:, 13:62])) <= {0.0, 1.0}
    v, covis = lab[:, 12], lab[:, 13:62].mean(1)
    # the goal sees part of the observation about as much as the observation sees part of the goal
    assert (v == 0).any() and (v >= 0.5).any()
    assert covis[v == 0].mean() < 0.05 and covis[v >= 0.5].mean() > 0.3
    assert np.corrcoef(v, covis)[0, 1] > 0.4
    corr = lab[:, 62:]
    assert set(np.unique(corr)) <= set(range(-1, 49)) and (corr[v >= 0.5] >= 0).mean() > 0.3


def test_correspondence_by_hand_on_a_wall():
    """A wall 2 m ahead; the second camera 16 px' worth to the right (16 * 2 / 56 m at 90 deg, 112 px):
    every patch lands one column to the left, the first column nowhere; a nearer occluder hides it."""
    from ans_debit.sim.labels import correspondence

    depth = np.full((112, 112), 2.0)
    T_dst = np.eye(4)
    T_dst[0, 3] = 16 * 2.0 / 56.0
    corr = correspondence(depth, 90.0, np.eye(4), depth, 90.0, T_dst).reshape(7, 7)
    want = np.arange(49).reshape(7, 7) - 1
    want[:, 0] = -1
    assert np.array_equal(corr, want)
    assert np.array_equal(correspondence(depth, 90.0, np.eye(4), depth, 90.0, np.eye(4)), np.arange(49))
    occluded = depth.copy()
    occluded[:, :56] = 1.0  # the left half of the second view sees something nearer
    c2 = correspondence(depth, 90.0, np.eye(4), occluded, 90.0, T_dst).reshape(7, 7)
    assert (c2[:, :4] == -1).all() and np.array_equal(c2[:, 5:], want[:, 5:])


def test_the_correspondence_loss_by_hand():
    from perception.train import correspondence_loss

    att = torch.tensor([[[0.5, 0.5], [0.9, 0.1]], [[0.25, 0.75], [1.0, 0.0]]])
    corr = torch.tensor([[1, 0], [-1, -1]])
    assert float(correspondence_loss(att, corr)) == pytest.approx(-(math.log(0.5) + math.log(0.9)) / 2)
    assert float(correspondence_loss(att, torch.full((2, 2), -1))) == 0.0


# --------------------------------------------------------------------------- in-batch pair reuse
def _group_chunk(goals=3, g=6):
    from dataclasses import asdict, replace

    from ans_debit.training.encoder import DataConfig, _chunk_job
    from ans_debit.training.pairs import PoolConfig

    data = replace(DataConfig(), scenes_per_chunk=1, group_views=g, pool=PoolConfig(goals=goals))
    return data, _chunk_job(("rpev", 0, 0, asdict(data)))


def test_view_groups_take_two_paths_of_one_apartment_with_their_goal_views():
    from ans_debit.sim.scenes import load_scene
    from ans_debit.training.encoder import view_groups
    from ans_debit.training.pairs import PoolConfig, render_pool

    pool = render_pool(load_scene("procedural:v1/5"), PoolConfig(goals=3), 0)
    groups = view_groups(pool, 6, np.random.default_rng(0))
    assert groups and all(len(m) == 6 and len(set(m.tolist())) == 6 for m in groups)
    for m in groups:
        goal_views = [int(x) for x in m if pool.part[x] < 0]
        assert len(goal_views) == 2 and goal_views[0] != goal_views[1] and pool.part[m[0]] < 0
        # the first half on the first goal's path, the second half on the second's
        assert set(pool.goal[m[:3]].tolist()) == {m[0]} and set(pool.goal[m[3:]].tolist()) == {m[3]}
    # within one couple of paths no view is used twice; three paths make two couples (the odd one out with
    # one of the others), so every path is in some group
    couples: dict = {}
    for m in groups:
        couples.setdefault((int(m[0]), int(m[3])), []).extend(int(x) for x in m if pool.part[x] >= 0)
    assert all(len(u) == len(set(u)) for u in couples.values()) and len(couples) == 2
    assert {q for c in couples for q in c} == set(np.nonzero(pool.part < 0)[0].tolist())
    one = render_pool(load_scene("procedural:v1/5"), PoolConfig(goals=1), 0)
    solo = view_groups(one, 4, np.random.default_rng(0))
    assert solo and all(one.part[m[0]] < 0 and (one.part[m[1:]] >= 0).all() for m in solo)


def test_group_labels_are_the_separate_pairs_labels_of_every_ordered_pair():
    """The reference: each ordered pair labelled on its own with the label functions, as the separate-pair
    chunks do (``ViewPool.label``, visibility of the observation in the goal, correspondence)."""
    from ans_debit.sim.labels import correspondence, visibility
    from ans_debit.sim.scenes import load_scene
    from ans_debit.training.encoder import label_group, ordered_pairs, view_groups
    from ans_debit.training.pairs import PoolConfig, render_pool

    pool = render_pool(load_scene("procedural:v1/5"), PoolConfig(goals=2), 0)
    members = view_groups(pool, 4, np.random.default_rng(1))[0]
    lab = label_group(pool, members)
    oi, gi = ordered_pairs(4)
    assert lab.shape == (12, 13 + 49 + 49) and sorted(zip(oi, gi)) == [
        (i, j) for i in range(4) for j in range(4) if i != j
    ]
    for row, i, j in zip(lab, oi, gi):
        o, q = int(members[i]), int(members[j])
        t, R, v = pool.label(o, q)
        views = (pool.depth[o], float(pool.hfov[o]), pool.T[o], pool.depth[q], float(pool.hfov[q]), pool.T[q])
        np.testing.assert_allclose(row[:3], t, atol=1e-5)
        np.testing.assert_allclose(row[3:12], R.reshape(-1), atol=1e-5)
        assert row[12] == pytest.approx(v, abs=1e-6)
        assert np.array_equal(row[13:62], visibility(*views).patches.reshape(-1).astype(np.float32))
        assert np.array_equal(row[62:], correspondence(*views).astype(np.float32))
    # the group holds pairs that overlap and the across-path pairs that mostly do not
    assert (lab[:, 12] > 0).any() and (lab[:, 12] == 0).any()


def test_group_batches_index_their_views_and_carry_their_labels():
    from ans_debit.training.encoder import make_batch, merge_chunks, ordered_pairs, to_tensor

    data, c = _group_chunk(goals=3, g=6)
    both = merge_chunks([c, c])  # group indices shifted with the images
    assert np.array_equal(both["groups"][len(c["groups"]) :], c["groups"] + len(c["rgb"]))
    b = make_batch("rpev", both, 5, 0, 12, 0.9, 49)
    assert b["views"].shape == (12, 3, 112, 112) and b["obs_idx"].shape == (2 * 30,) and "w" not in b
    again = make_batch("rpev", both, 5, 0, 12, 0.9, 49)
    assert torch.equal(b["views"], again["views"]) and torch.equal(b["v"], again["v"])
    # which groups were drawn: find each block of 6 views among the chunk's groups, and check its labels
    oi, gi = ordered_pairs(6)
    views = to_tensor(both["rgb"])
    for k in range(2):
        block = b["views"][6 * k : 6 * k + 6]
        hits = [r for r, m in enumerate(both["groups"]) if torch.equal(views[m], block)]
        assert hits
        lab = both["group_labels"][hits[0]]
        assert np.allclose(b["v"][30 * k : 30 * k + 30].numpy(), lab[:, 12])
        assert torch.equal(b["obs_idx"][30 * k : 30 * k + 30], torch.from_numpy(6 * k + oi))
        assert torch.equal(b["goal_idx"][30 * k : 30 * k + 30], torch.from_numpy(6 * k + gi))
    # ranks split the groups, not the pairs of a group
    r0 = make_batch("rpev", both, 5, 0, 12, 0.9, 49, rank=0, world=2)
    r1 = make_batch("rpev", both, 5, 0, 12, 0.9, 49, rank=1, world=2)
    assert torch.equal(torch.cat([r0["views"], r1["views"]]), b["views"]) and len(r0["v"]) == 30
    with pytest.raises(ValueError, match="not a multiple of --group-views 6"):
        make_batch("rpev", both, 5, 0, 8, 0.9, 49)


def test_pair_weights_give_each_bin_the_share_balanced_draws_would():
    """Reference: the share of bin b among ``balanced`` draws is (1 - s) p_b + s / (non-empty bins)."""
    from ans_debit.training.encoder import pair_weights, v_bin

    rng = np.random.default_rng(0)
    v = np.concatenate([np.zeros(70), rng.uniform(0.3, 0.5, 20), rng.uniform(0.8, 1.0, 10)])
    for s in (0.0, 0.5, 1.0):
        w = pair_weights(v, s)
        assert w.mean() == pytest.approx(1.0)
        share = [w[v_bin(v) == b].sum() / len(v) for b in (0, 2, 4)]
        p = np.array([0.7, 0.2, 0.1])
        assert np.allclose(share, (1 - s) * p + s / 3), (s, share)


def test_weighted_rpev_loss_counts_each_pair_by_its_weight():
    """Weights (2, 0) on two different pairs give the unweighted loss of the first pair twice."""
    from perception.train import rpev_loss

    g = torch.Generator().manual_seed(0)
    P = 2
    out = RPEVOut(
        t=torch.randn(P, 3, generator=g),
        R=torch.eye(3).expand(P, 3, 3) + 0.1 * torch.randn(P, 3, 3, generator=g),
        v=torch.rand(P, generator=g),
        R_raw=torch.randn(P, 3, 3, generator=g),
        covis=torch.randn(P, 49, generator=g),
    )
    lab = dict(t=torch.randn(P, 3, generator=g), R=torch.eye(3).expand(P, 3, 3), v=torch.tensor([0.6, 0.3]))
    covis = (torch.rand(P, 49, generator=g) > 0.5).float()
    att = torch.softmax(torch.randn(P, 49, 49, generator=g), -1)
    corr = torch.randint(-1, 49, (P, 49), generator=g)

    def first_twice(x):
        return torch.stack([x[0], x[0]])

    kw = dict(covis_weight=1.0, corr_weight=1.0)
    w_total, w_parts = rpev_loss(
        out, **lab, tau=0.1, rot_reg=0.0, covis=covis, attention=att, corr=corr, w=torch.tensor([2.0, 0.0]), **kw
    )
    dup = RPEVOut(*(first_twice(x) for x in out))
    r_total, r_parts = rpev_loss(
        dup,
        **{k: first_twice(x) for k, x in lab.items()},
        tau=0.1,
        rot_reg=0.0,
        covis=first_twice(covis),
        attention=first_twice(att),
        corr=first_twice(corr),
        **kw,
    )
    for k in ("v", "t", "R", "covis", "corr"):
        assert w_parts[k] == pytest.approx(r_parts[k], rel=1e-5), k
    ones, _ = rpev_loss(out, **lab, tau=0.1, rot_reg=0.0, covis=covis, attention=att, corr=corr, w=torch.ones(P), **kw)
    none, _ = rpev_loss(out, **lab, tau=0.1, rot_reg=0.0, covis=covis, attention=att, corr=corr, **kw)
    assert float(ones) == pytest.approx(float(none))


@pytest.mark.trains
def test_a_grouped_run_counts_every_ordered_pair_and_resumes_exactly(tmp_path, monkeypatch):
    import perception.train as pt
    from ans_debit.cli import build_parser, train_configs
    from ans_debit.training.encoder import train

    monkeypatch.setenv("ANS_DEBIT_CACHE", str(tmp_path / "cache"))
    grouped = ("--group-views", "4", "--batch-size", "8", "--snapshot-every", "2", "--steps", "4")

    def configs(out):
        return train_configs(build_parser().parse_args(_train_cmd(out, *grouped)[3:]))

    train(*configs(tmp_path / "full"), tmp_path / "full", show_progress=False)
    card = json.loads((tmp_path / "full" / "model.json").read_text())
    assert card["steps"] == 4 and card["pairs_seen"] == 4 * 8 * 3 and card["views_encoded"] == 4 * 8
    snaps = sorted(p.name for p in (tmp_path / "full" / "snapshots").glob("*.safetensors"))
    assert snaps == ["step-0000002.safetensors", "step-0000004.safetensors"]
    snap = json.loads((tmp_path / "full" / "snapshots" / "step-0000002.json").read_text())
    assert snap["steps"] == 2 and snap["pairs_seen"] == 2 * 8 * 3 and 0 < snap["train_seconds"] < card["train_seconds"]
    # stopped after two steps (Ctrl-C), then resumed: the same weights as the run that did not stop
    real = pt.train_step
    calls = []

    def stop_at_third(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(pt, "train_step", stop_at_third)
    with pytest.raises(KeyboardInterrupt):
        train(*configs(tmp_path / "part"), tmp_path / "part", show_progress=False)
    monkeypatch.setattr(pt, "train_step", real)
    assert json.loads((tmp_path / "part" / "state.safetensors.json").read_text())["step"] == 2
    train(*configs(tmp_path / "part"), tmp_path / "part", resume=True, show_progress=False)
    a = (tmp_path / "full" / "model.safetensors").read_bytes()
    assert a == (tmp_path / "part" / "model.safetensors").read_bytes()
    # bad settings: one line each
    for extra, msg in (
        (("--group-views", "5"), "even number of at least 4"),
        (("--group-views", "4", "--batch-size", "6"), "must be a multiple of it"),
    ):
        r = subprocess.run(
            _train_cmd(tmp_path / "bad", "--steps", "1", *extra), capture_output=True, text=True, cwd=ROOT, timeout=300
        )
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and msg in r.stderr, r.stderr


def test_the_remade_command_keeps_the_goal_camera_and_reads_older_configs():
    """``command_from_config`` spells out every setting, the pair maker's goal camera included (without it
    a stage trained on Instance-ImageNav pairs had no command on its card), and still reads configs made
    before the setting existed (they ran with the agent's camera)."""
    import json
    from dataclasses import asdict

    from ans_debit.base.rundir import dumps
    from ans_debit.cli import build_parser
    from ans_debit.cli.train import command_from_config, train_configs

    argv = ["train", "rpev", "--variant", "debit-n", "--steps", "3", "--goal-camera", "mixed", "--out", "R"]
    cfg, data = train_configs(build_parser().parse_args(argv))
    doc = json.loads(dumps({"train": asdict(cfg), "data": asdict(data)}))
    cmd = command_from_config(doc, "R")
    assert cmd is not None and "--goal-camera mixed" in cmd
    del doc["data"]["pool"]["goal_camera"]  # a config from before the setting
    old = command_from_config(doc, "R")
    assert old is not None and "--goal-camera agent" in old


def test_every_encoder_training_flag_is_spelled_out_on_the_card():
    """Each option of ``train croco|rpev`` that sets the run's config has its entry in ``lineage.FLAGS``, so
    a stage trained with it keeps a command on its card (``--v2-share`` had none: a stage trained on v2
    scenes was exported with the command None); and that command makes the same config again."""
    import json
    from dataclasses import asdict

    from ans_debit.base.rundir import dumps
    from ans_debit.cli import build_parser
    from ans_debit.cli.train import command_from_config, train_configs
    from ans_debit.training.lineage import FLAGS

    parser = build_parser()
    sub = next(a for a in parser._subparsers._group_actions if a.dest == "command").choices["train"]
    rpev = next(a for a in sub._subparsers._group_actions).choices["rpev"]
    options = {s[2:] for a in rpev._actions for s in a.option_strings if s.startswith("--")}
    not_settings = {"help", "out", "resume", "json", "freeze-encoder"}  # freeze: a switch, spelled out apart
    assert options - not_settings == {f for f, _ in FLAGS}
    argv = ["train", "rpev", "--variant", "debit-n", "--v2-share", "0.5", "--out", "R"]
    cfg, data = train_configs(parser.parse_args(argv))
    doc = json.loads(dumps({"train": asdict(cfg), "data": asdict(data)}))
    cmd = command_from_config(doc, "R")
    assert cmd is not None and "--v2-share 0.5" in cmd
    again = train_configs(parser.parse_args(cmd.split()[1:]))
    assert json.loads(dumps({"train": asdict(again[0]), "data": asdict(again[1])})) == doc


def test_resume_check_reads_nested_settings_added_later():
    """A training run's config.json from before ``data.pool.goal_camera`` existed resumes under the agent's
    camera (the value it ran with), and is refused under another one."""
    from ans_debit.training.lineage import resume_difference

    old = {"train": {"steps": 3}, "data": {"pool": {"goals": 6}}}
    same = {"train": {"steps": 3}, "data": {"pool": {"goals": 6, "goal_camera": "agent"}}}
    other = {"train": {"steps": 3}, "data": {"pool": {"goals": 6, "goal_camera": "mixed"}}}
    assert resume_difference(old, same) is None
    d = resume_difference(old, other)
    assert d is not None and d[0].endswith("goal_camera") and d[2] == "mixed"


def test_lineage_keeps_the_card_the_run_started_from_when_that_file_is_replaced(tmp_path):
    """A run continues a shipped checkpoint, whose file is later overwritten by the run's own export (the
    ship step): exporting again must list the run once, with the hash of the file it started from."""
    from ans_debit.base.errors import UserError
    from ans_debit.base.rundir import file_sha as _file_sha
    from ans_debit.training.lineage import init_record, lineage

    ship = tmp_path / "ship" / "enc.safetensors"
    ship.parent.mkdir()
    ship.write_bytes(b"stage one weights")
    earlier = {"run": "/gone/stage1", "task": "rpev", "steps": 5, "pairs_seen": 80, "train_seconds": 1.0}
    ship.with_suffix(".json").write_text(json.dumps({"card": {"stages": [earlier]}}))
    started_sha = _file_sha(ship)

    def make_run(name, record):
        run = tmp_path / name
        run.mkdir()
        train = {"task": "rpev", "seed": 3, "init": str(ship), "batch_size": 16}
        (run / "config.json").write_text(json.dumps({"train": train, "data": {"group_views": 8}}))
        (run / "model.json").write_text(
            json.dumps({"config": {"variant": "debit-n"}, "steps": 7, "train_seconds": 2.0})
        )
        (run / "model.safetensors").write_bytes(b"x")
        if record:
            (run / "init.json").write_text(json.dumps(init_record(str(ship))))
        return run

    run, old = make_run("seg", True), make_run("old", False)
    assert [s["run"] for s in lineage(run)] == ["/gone/stage1", str(run.resolve())]
    assert [s["run"] for s in lineage(old)] == ["/gone/stage1", str(old.resolve())]
    # the ship step: the run's export replaces the file it started from
    own = lineage(run)
    ship.write_bytes(b"stage two weights")
    ship.with_suffix(".json").write_text(json.dumps({"card": {"stages": own}}))
    again = lineage(run)
    assert [s["run"] for s in again] == ["/gone/stage1", str(run.resolve())]
    assert again[-1]["init_sha256"] == started_sha != _file_sha(ship)
    assert sum(s["pairs_seen"] for s in again) == 80 + 7 * 16
    # a run from before init.json cannot know what it started from: a one-line refusal, not a doubled stage
    ship.with_suffix(".json").write_text(json.dumps({"card": {"stages": lineage(old)}}))
    with pytest.raises(UserError, match="own export"):
        lineage(old)


def _chunk_of(args):
    return {"c": np.array([args[2]])}


@dataclass(frozen=True)
class _TinyData:
    steps_per_chunk: int = 2
    mix_chunks: int = 1
    workers: int = 0
    prefetch: int = 1


def test_a_signal_in_the_middle_of_a_step_is_saved_after_the_whole_step(tmp_path):
    """SIGTERM while a step is half done (the forward pass has moved batch-norm statistics, the optimiser has
    not stepped): the train state saved on the way out holds that step whole, so --resume repeats nothing."""
    import signal
    from types import SimpleNamespace

    from ans_debit.base.errors import Terminated, reset_stop
    from ans_debit.cli import _on_signal
    from ans_debit.training.scaffold import TrainingRun, run_steps
    from perception.train import load_state

    model = torch.nn.Linear(1, 1, bias=False)
    torch.nn.init.zeros_(model.weight)
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    cfg = SimpleNamespace(steps=6, eval_every=100, ckpt_every=100, seed=0)
    data = _TinyData()

    def one_step(chunk, step):
        with torch.no_grad():
            model.weight += 1.0  # the first half of the update
        if step == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        with torch.no_grad():
            model.weight += 1.0  # the second half
        return {"loss": 0.0}, 0.0

    previous = signal.signal(signal.SIGTERM, _on_signal)
    reset_stop()
    try:
        with TrainingRun(tmp_path / "run", {"x": 1}, False, None, lambda a, b: None) as run:
            with pytest.raises(Terminated):
                run_steps(
                    run, cfg, data, "t", _chunk_of, one_step, dict, model, opt, 0,
                    merge=lambda recent: recent[-1], rate_name="x", per_step=1, desc="t", bar_disable=True,
                )  # fmt: skip
    finally:
        signal.signal(signal.SIGTERM, previous)
        reset_stop()
    saved = torch.nn.Linear(1, 1, bias=False)
    meta = load_state(tmp_path / "run" / "state.safetensors", saved, torch.optim.SGD(saved.parameters(), lr=1.0))
    assert meta["step"] == 3
    assert float(saved.weight.detach()) == 2.0 * meta["step"]  # every saved step whole: 6, not the 5 of a half step
