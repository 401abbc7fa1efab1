"""Episodes in lockstep through batched networks (ans_debit.runs.batching, ``run --batch-episodes K``): every line
the same as running the episodes one by one, the batched networks checked against single calls."""

import json
import shutil

import numpy as np
import pytest
import torch

from ans_debit.base.configtools import with_value
from ans_debit.runs.batching import Batcher, ExactBatch
from ans_debit.runs.config import RunConfig
from ans_debit.runs.runner import resolve, run_episodes, run_lockstep, run_one


def make_cfg(**kw) -> RunConfig:
    cfg = RunConfig()
    for k, v in kw.items():
        cfg = with_value(cfg, k, v)
    return cfg


def test_lockstep_records_equal_one_by_one_default_pipeline():
    """The default pipeline (learned mapper, corrected pose, DEBiT), five val episodes two at a time: a slot
    refills while the other episode goes on (episode 3 STOPs early, episode 4 takes its slot beside episode 2),
    and the records come back in order, equal. (A low T makes the agent go for the first faint sighting and
    STOP early, so that the episodes end apart; the look judging every view, not only the one facing the goal's
    heading, lets that STOP come within 60 steps.)"""
    over = {"episodes.num_episodes": 5, "env.max_steps": 60, "agent.switch.threshold": 0.05}
    cfg, eps = resolve(make_cfg(**over, **{"agent.switch.confirm_facing": False}))
    todo = list(enumerate(eps))
    single = [run_one(cfg, i, e) for i, e in todo]
    b = Batcher()
    batched = list(run_lockstep(cfg, todo, 2, b))
    assert [r["index"] for r in batched] == [i for i, _ in todo]
    for a, c in zip(single, batched):
        assert json.dumps(a, sort_keys=True) == json.dumps(c, sort_keys=True), a["index"]
    steps = [r["steps"] for r in single]
    assert steps[3] < steps[2] == 60, f"episode 3 should end before episode 2 here, so that 4 refills its slot: {steps}"
    # the networks did run on batches (the check of the first batch of each size passed on this machine, or
    # this test is not testing the batched path)
    trusted = b.trusted()
    assert set(trusted) == {"debit", "mapper"} and "2" in trusted["debit"], trusted
    assert any(trusted["debit"].values()), f"no batch of the detector was trusted here: {trusted}"
    assert b.seconds["perception"] > 0 and b.seconds["mapper"] > 0


def test_run_directory_lines_equal_across_batch_sizes_and_workers(tmp_path):
    cfg = make_cfg(**{"episodes.num_episodes": 3, "env.max_steps": 40, "agent.perception": "oracle"})
    ref = tmp_path / "k1"
    run_episodes(cfg, ref, show_progress=False)
    lines = (ref / "episodes.jsonl").read_text()
    for name, kw in (("k3", dict(batch_episodes=3)), ("k2w2", dict(batch_episodes=2, workers=2))):
        run_episodes(cfg, tmp_path / name, show_progress=False, **kw)
        assert (tmp_path / name / "episodes.jsonl").read_text() == lines, name
        a, b = (json.loads((d / "summary.json").read_text()) for d in (ref, tmp_path / name))
        assert a == b


def test_lockstep_resume_runs_only_the_missing_episodes(tmp_path):
    cfg = make_cfg(**{"episodes.num_episodes": 4, "env.max_steps": 40, "agent.perception": "oracle"})
    run_episodes(cfg, tmp_path / "a", show_progress=False)
    full = (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()
    part = tmp_path / "b"
    shutil.copytree(tmp_path / "a", part)  # a run that lost its last two lines (and its summary)
    (part / "summary.json").unlink()
    (part / "episodes.jsonl").write_text("\n".join(full[:2]) + "\n")
    run_episodes(cfg, part, resume=True, show_progress=False, batch_episodes=3)
    assert sorted((part / "episodes.jsonl").read_text().splitlines()) == sorted(full)


def test_exact_batch_trusts_a_size_only_when_its_first_batch_equals_the_single_calls():
    calls = {"batch": 0, "single": 0}

    def single(x):
        calls["single"] += 1
        return x * 2.0

    def exact(xs):
        calls["batch"] += 1
        return [x * 2.0 for x in xs]

    def off(xs):  # rounds differently for a batch, as a kernel chosen for another shape may
        calls["batch"] += 1
        return [x * 2.0 + (1e-7 if len(xs) == 3 else 0.0) for x in xs]

    eb = ExactBatch(exact, single, lambda a, b: a == b, checks=2)
    assert eb([1.0, 2.0]) == [2.0, 4.0] and calls == {"batch": 1, "single": 2}  # first batches: both ways
    assert eb.trusted == {}
    assert eb([3.0, 4.0]) == [6.0, 8.0] and calls == {"batch": 2, "single": 4}
    assert eb([5.0, 6.0]) == [10.0, 12.0] and calls == {"batch": 3, "single": 4}  # then batched only
    assert eb.trusted == {2: True}
    calls.update(batch=0, single=0)
    eb = ExactBatch(off, single, lambda a, b: a == b, checks=1)
    assert eb([1.0, 2.0, 3.0]) == [2.0, 4.0, 6.0]  # the single calls' results, not the batch's
    assert eb([1.0, 2.0, 3.0]) == [2.0, 4.0, 6.0] and eb.trusted == {3: False}
    assert calls == {"batch": 1, "single": 6}  # a distrusted size never runs batched again
    assert eb([5.0, 6.0]) == [10.0, 12.0] and eb.trusted == {3: False, 2: True}
    assert eb([7.0]) == [14.0]  # one row: the single call


def test_rpev_rows_and_stacked_goal_memories_against_single_calls():
    """Each row of a batch against the single call of its own observation and goal (random weights; equal
    to rounding, whatever the machine's kernels: ExactBatch decides whether bit-equal)."""
    from perception.config import variant
    from perception.model import Binocular, stack_memories

    torch.manual_seed(0)
    m = Binocular(variant("debit-n")).eval()
    g = torch.Generator().manual_seed(1)
    obs, goals = torch.rand(3, 3, 112, 112, generator=g), torch.rand(3, 3, 112, 112, generator=g)
    with torch.no_grad():
        mems = [m.goal_memory(goals[i : i + 1]) for i in range(3)]
        rows = m.rpev_rows(obs, stack_memories(mems))
        for i in range(3):
            one = m.rpev(obs[i : i + 1], mems[i])
            for a, b in zip(one[:4], rows[i][:4]):
                torch.testing.assert_close(a, b, rtol=0, atol=1e-5)
        other = m.rpev(obs[0:1], mems[1])  # the goals matter: a row paired with another goal differs
        assert (other.t - rows[0].t).abs().max() > 1e-4


def test_mapper_forward_rows_against_single_frames():
    from mapping.learned import LearnedMapper, LearnedMapperConfig

    torch.manual_seed(0)
    m = LearnedMapper(LearnedMapperConfig(design="bev")).eval()
    x = torch.rand(3, 3, m.config.input_px, m.config.input_px, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        rows = m.forward_rows(x)
        for i in range(3):
            torch.testing.assert_close(rows[i : i + 1], m(x[i : i + 1]), rtol=0, atol=1e-5)
        assert (rows[0] - rows[1]).abs().max() > 1e-3


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--batch-episodes", "0"], "--batch-episodes"),
        (["--batch-episodes", "2", "--rrd", "REC"], "use --batch-episodes 1 with it"),
    ],
)
def test_bad_batch_episodes_is_a_one_line_error(tmp_path, capsys, argv, msg):
    from ans_debit.cli import main

    argv = [a.replace("REC", str(tmp_path / "rec")) for a in argv]
    try:
        code = main(["run", "--episodes", "1", "--out", str(tmp_path / "r"), *argv])
    except SystemExit as e:  # argparse's own refusal of a value out of range
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "r").exists()


def test_bench_batch_sizes_are_checked():
    from ans_debit.base.errors import UserError
    from ans_debit.cli.bench import _batch_sizes

    assert _batch_sizes("1,4,16") == (1, 4, 16) and _batch_sizes("none") == ()
    for bad in ("0,4", "a", "1,300"):
        with pytest.raises(UserError):
            _batch_sizes(bad)


def test_lockstep_observations_are_each_episodes_own():
    """Two slots never share an environment: the frames a batch sends belong to each episode."""
    cfg, eps = resolve(make_cfg(**{"episodes.num_episodes": 2, "env.max_steps": 3, "agent.perception": "oracle"}))
    seen = []

    class Spy(Batcher):
        def prefetch(self, runs):
            seen.append([id(r.env) for r in runs])
            assert all(np.array_equal(r.obs["rgb"], r.env._obs()["rgb"]) for r in runs)
            super().prefetch(runs)

    list(run_lockstep(cfg, list(enumerate(eps)), 2, Spy()))
    assert seen and all(len(set(s)) == len(s) for s in seen)
