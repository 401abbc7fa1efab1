"""Exact shared-prefix forking of threshold sweeps (ans_debit.runs.forking, ans_debit.runs.sweep): every line of a
forked sweep equals the line of an independent run with that T, resumes and workers included."""

import json

import pytest

from ans_debit.agent.config import SwitchConfig
from ans_debit.agent.navigator import threshold_rhs
from ans_debit.base.configtools import with_value
from ans_debit.runs.config import RunConfig
from ans_debit.runs.forking import fork_problem, split_by_answers
from ans_debit.runs.runner import run_episodes
from ans_debit.runs.sweep import run_sweep, threshold_name


def make_cfg(**kw) -> RunConfig:
    cfg = RunConfig()
    for k, v in kw.items():
        cfg = with_value(cfg, k, v)
    return cfg


def independent_lines(cfg, t, out):
    run_episodes(with_value(cfg, "agent.switch.threshold", t), out, show_progress=False)
    return (out / "episodes.jsonl").read_text()


def test_split_by_answers_against_direct_comparisons():
    sw = SwitchConfig(release_ratio=0.8, confirm_ratio=0.6)
    group = [0.1, 0.3, 0.5, 0.55, 0.7, 0.9]
    tests = [(0.52, None, True), (0.42, "release_ratio", True), (0.33, "confirm_ratio", False)]
    classes = split_by_answers(tests, sw, group)
    # the reference: each T's answers written out by hand from the rules (x > T, x > 0.8 T, x >= 0.6 T)
    answers = {t: (0.52 > t, 0.42 > 0.8 * t, 0.33 >= 0.6 * t) for t in group}
    expect: dict = {}
    for t in group:
        expect.setdefault(answers[t], []).append(t)
    assert classes == list(expect.values())
    assert classes[0][0] == 0.1  # the branch's own threshold's class comes first
    assert sum(len(c) for c in classes) == len(group)
    # >= against > at the boundary: 0.3 >= 0.6 * 0.5 holds, 0.3 > 0.6 * 0.5 does not
    assert split_by_answers([(0.3, "confirm_ratio", False)], sw, [0.5]) == [[0.5]]
    assert split_by_answers([(0.3, "confirm_ratio", False), (0.3, "confirm_ratio", True)], sw, [0.4, 0.5]) == [
        [0.4],
        [0.5],
    ]
    assert threshold_rhs(sw.__class__(threshold=0.5, release_ratio=0.8), "release_ratio") == pytest.approx(0.4)


def test_forked_sweep_equals_independent_runs_default_pipeline(tmp_path):
    """The default pipeline (learned mapper, corrected pose, DEBiT): two val episodes whose switch steps
    differ across the thresholds within the step cap (with the shipped encoder both switch within 90 steps
    at T = 0.1 and not at all at T = 0.9), so the sweep forks in both."""
    cfg = make_cfg(**{"episodes.num_episodes": 2, "env.max_steps": 90})
    ts = [0.1, 0.9]
    stats: dict = {}
    run_sweep(cfg, ts, tmp_path / "sw", show_progress=False, stats_out=stats)
    assert stats["forked"] and stats["forks"] >= 2, stats
    assert 0 < stats["executed_steps"] < stats["independent_steps"]
    per_t = {}
    for t in ts:
        forked = (tmp_path / "sw" / threshold_name(t) / "episodes.jsonl").read_text()
        ind = independent_lines(cfg, t, tmp_path / f"ind-{t}")
        assert forked == ind, f"T = {t}: the forked lines differ from an independent run's"
        a = json.loads((tmp_path / "sw" / threshold_name(t) / "summary.json").read_text())
        b = json.loads((tmp_path / f"ind-{t}" / "summary.json").read_text())
        assert a == b
        per_t[t] = [json.loads(x)["switch_step"] for x in forked.splitlines()]
    assert len({tuple(v) for v in per_t.values()}) > 1, "the thresholds should behave differently here"


def test_forked_sweep_resumes_a_threshold_missing_episodes_and_workers_agree(tmp_path):
    cfg = make_cfg(
        **{"episodes.num_episodes": 3, "env.max_steps": 150, "agent.perception": "oracle", "agent.mapper": "gt"}
    )
    ts = [0.2, 0.6]
    run_sweep(cfg, ts, tmp_path / "full", show_progress=False)
    run_sweep(cfg, ts, tmp_path / "two", workers=2, show_progress=False)
    for t in ts:
        sub = threshold_name(t)
        assert (tmp_path / "two" / sub / "episodes.jsonl").read_text() == (
            tmp_path / "full" / sub / "episodes.jsonl"
        ).read_text()
    # a sweep stopped early: T = 0.6 lost its last episode (and its summary), T = 0.2 kept all
    part = tmp_path / "part"
    import shutil

    shutil.copytree(tmp_path / "full", part)
    f = part / threshold_name(0.6) / "episodes.jsonl"
    lines = f.read_text().splitlines()
    f.write_text("\n".join(lines[:-1]) + "\n")
    (part / threshold_name(0.6) / "summary.json").unlink()
    stats: dict = {}
    run_sweep(cfg, ts, part, resume=True, show_progress=False, stats_out=stats)
    assert stats["episodes_run"] == 1
    for t in ts:
        sub = threshold_name(t)
        for name in ("episodes.jsonl", "summary.json"):
            assert (part / sub / name).read_text() == (tmp_path / "full" / sub / name).read_text()
    assert "forked across the thresholds" in (tmp_path / "full" / "sweep.md").read_text()


def test_settings_that_cannot_fork_run_independently_and_say_so(tmp_path):
    cfg = make_cfg(
        **{
            "episodes.num_episodes": 2,
            "env.max_steps": 80,
            "agent.perception": "oracle",
            "agent.mapper": "gt",
            "agent.pose": "gt",
            "agent.switch.rule": "evidence",
        }
    )
    assert "evidence" in fork_problem(cfg)
    assert fork_problem(with_value(cfg, "agent.switch.rule", "first")) is None
    assert "recording" in fork_problem(with_value(cfg, "agent.switch.rule", "first"), recording=True)
    stats: dict = {}
    run_sweep(cfg, [0.3, 0.7], tmp_path / "sw", show_progress=False, stats_out=stats)
    assert not stats["forked"] and "evidence" in stats["why"]
    md = (tmp_path / "sw" / "sweep.md").read_text()
    assert "one after another" in md and "evidence" in md
    assert (tmp_path / "sw" / threshold_name(0.7) / "episodes.jsonl").read_text() == independent_lines(
        cfg, 0.7, tmp_path / "ind"
    )


# ------------------------------------------------------------------------------------------- Ray
RAY_FAST = {
    "episodes.num_episodes": 3,
    "env.max_steps": 100,
    "agent.perception": "oracle",
    "agent.mapper": "gt",
    "agent.pose": "gt",
}


def test_ray_address_without_ray_is_a_one_line_error(tmp_path, monkeypatch):
    import sys

    from ans_debit.base.errors import UserError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    cfg = make_cfg(**RAY_FAST)
    with pytest.raises(UserError, match=r"needs Ray.*pip install 'ans-debit\[ray\]'"):
        run_episodes(cfg, tmp_path / "run", ray_address="local", show_progress=False)
    with pytest.raises(UserError, match="needs Ray"):
        run_sweep(cfg, [0.3, 0.6], tmp_path / "sw", ray_address="local", show_progress=False)
    assert not (tmp_path / "run").exists() and not (tmp_path / "sw").exists()


def test_a_bad_or_unreachable_ray_address_is_refused_before_anything_is_written(tmp_path):
    pytest.importorskip("ray")
    import socket

    from ans_debit.base.errors import UserError

    cfg = make_cfg(**RAY_FAST)
    with pytest.raises(UserError, match="is not HOST:PORT"):
        run_episodes(cfg, tmp_path / "a", ray_address="nonsense", show_progress=False)
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # a port nobody listens on
    with pytest.raises(UserError, match="cannot reach the Ray cluster"):
        run_episodes(cfg, tmp_path / "b", ray_address=f"127.0.0.1:{port}", show_progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.ray
def test_ray_tasks_give_the_lines_of_worker_processes_runs_and_forked_sweeps(tmp_path):
    pytest.importorskip("ray")
    cfg = make_cfg(**RAY_FAST)
    run_episodes(cfg, tmp_path / "procs", workers=2, show_progress=False)
    run_episodes(cfg, tmp_path / "ray", workers=2, ray_address="local", show_progress=False)
    assert (tmp_path / "ray" / "episodes.jsonl").read_text() == (tmp_path / "procs" / "episodes.jsonl").read_text()
    # resumable as today: a run that lost its last episode finishes on Ray with the same lines
    lines = (tmp_path / "procs" / "episodes.jsonl").read_text().splitlines()
    (tmp_path / "ray" / "episodes.jsonl").write_text("\n".join(lines[:1]) + "\n")
    run_episodes(cfg, tmp_path / "ray", workers=2, ray_address="local", resume=True, show_progress=False)
    assert (tmp_path / "ray" / "episodes.jsonl").read_text().splitlines() == lines
    # episodes in lockstep inside each Ray task (--batch-episodes): the same lines
    run_episodes(cfg, tmp_path / "ray-k2", workers=2, ray_address="local", batch_episodes=2, show_progress=False)
    assert (tmp_path / "ray-k2" / "episodes.jsonl").read_text().splitlines() == lines
    ts = [0.2, 0.6]
    run_sweep(cfg, ts, tmp_path / "sw-procs", workers=2, show_progress=False)
    run_sweep(cfg, ts, tmp_path / "sw-ray", workers=2, ray_address="local", show_progress=False)
    for t in ts:
        sub = threshold_name(t)
        assert (tmp_path / "sw-ray" / sub / "episodes.jsonl").read_text() == (
            tmp_path / "sw-procs" / sub / "episodes.jsonl"
        ).read_text()
    # a setting swept beside T (--vary) on Ray: every (value, T) cell as with worker processes
    from ans_debit.runs.sweep import variant_name

    vary = ("agent.switch.gate_m", [1.0, 2.0])
    run_sweep(cfg, ts, tmp_path / "v-procs", workers=2, show_progress=False, vary=vary)
    run_sweep(cfg, ts, tmp_path / "v-ray", workers=2, ray_address="local", show_progress=False, vary=vary)
    for v in vary[1]:
        for t in ts:
            cell = f"{variant_name(vary[0], v)}/{threshold_name(t)}/episodes.jsonl"
            assert (tmp_path / "v-ray" / cell).read_text() == (tmp_path / "v-procs" / cell).read_text()


def test_forked_instance_imagenav_sweep_equals_independent_runs(tmp_path):
    """Instance-ImageNav's object mode adds a comparison with T (a close sighting confirms the target)."""
    cfg = make_cfg(
        **{
            "episodes.task": "instance_imagenav",
            "episodes.num_episodes": 2,
            "env.max_steps": 150,
            "agent.perception": "oracle",
            "agent.mapper": "gt",
            "agent.pose": "gt",
        }
    )
    ts = [0.3, 0.8]
    stats: dict = {}
    run_sweep(cfg, ts, tmp_path / "sw", show_progress=False, stats_out=stats)
    assert stats["forked"] and stats["forks"] >= 1, stats
    for t in ts:
        forked = (tmp_path / "sw" / threshold_name(t) / "episodes.jsonl").read_text()
        assert forked == independent_lines(cfg, t, tmp_path / f"ind-{t}"), f"T = {t}"


# ------------------------------------------------------------------- a setting swept beside T (--vary)
def _varied_lines_equal_independent(cfg, key, values, ts, sw, tmp_path):
    from ans_debit.runs.sweep import variant_name

    for v in values:
        for t in ts:
            cell = sw / variant_name(key, v) / threshold_name(t)
            ind = tmp_path / f"ind-{v}-{t}"
            lines = independent_lines(with_value(cfg, key, v), t, ind)
            assert (cell / "episodes.jsonl").read_text() == lines, f"{key}={v}, T = {t}: the lines differ"
            assert json.loads((cell / "summary.json").read_text()) == json.loads((ind / "summary.json").read_text())


def test_a_setting_read_after_the_switch_forks_there_and_equals_independent_runs(tmp_path):
    """The STOP distance is read only once the agent seeks the goal: every value shares the exploring
    prefix, and each (value, T) directory holds an independent run's lines."""
    cfg = make_cfg(**{**RAY_FAST, "env.max_steps": 200})
    key, values, ts = "agent.switch.stop_distance_m", [0.25, 0.5], [0.3, 0.7]
    stats: dict = {}
    rows = run_sweep(cfg, ts, tmp_path / "sw", show_progress=False, stats_out=stats, vary=(key, values))
    assert stats["values_forked"] and stats["value_forks"] >= 1, stats
    assert stats["first_read_steps"] and min(stats["first_read_steps"]) > 0, stats  # not while starting
    assert stats["executed_steps"] < stats["independent_steps"] and stats["restarted"] == 0
    assert [(r[key], r["threshold"]) for r in rows] == [(v, t) for v in values for t in ts]
    _varied_lines_equal_independent(cfg, key, values, ts, tmp_path / "sw", tmp_path)
    csv = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert csv[0].startswith(f"{key},threshold,") and len(csv) == 1 + len(values) * len(ts)
    assert "forked across the values" in (tmp_path / "sw" / "sweep.md").read_text()


def test_a_setting_swept_beside_T_under_the_default_pipeline_equals_independent_runs(tmp_path):
    """The long-term goal period is first read after the initial spin: the learned mapper's, the corrected
    pose's and DEBiT's states are copied with the new value swapped in."""
    cfg = make_cfg(**{"episodes.num_episodes": 2, "env.max_steps": 50})
    key, values, ts = "agent.global_every_steps", [15, 25], [0.1, 0.9]
    stats: dict = {}
    run_sweep(cfg, ts, tmp_path / "sw", show_progress=False, stats_out=stats, vary=(key, values))
    assert stats["values_forked"] and min(stats["first_read_steps"]) > 30 and stats["restarted"] == 0, stats
    _varied_lines_equal_independent(cfg, key, values, ts, tmp_path / "sw", tmp_path)


def test_a_setting_read_while_starting_runs_each_value_from_the_start(tmp_path):
    cfg = make_cfg(**{**RAY_FAST, "episodes.num_episodes": 2, "env.max_steps": 60})
    key, values, ts = "seed", [0, 7], [0.4]
    stats: dict = {}
    run_sweep(cfg, ts, tmp_path / "sw", show_progress=False, stats_out=stats, vary=(key, values))
    assert stats["values_forked"] and stats["first_read_steps"] == [0, 0], stats
    _varied_lines_equal_independent(cfg, key, values, ts, tmp_path / "sw", tmp_path)


def test_a_varied_sweep_resumes_and_workers_agree(tmp_path):
    import shutil

    from ans_debit.runs.sweep import variant_name

    cfg = make_cfg(**{**RAY_FAST, "env.max_steps": 120})
    vary = ("agent.switch.gate_m", [1.0, 2.0])
    ts = [0.2, 0.6]
    run_sweep(cfg, ts, tmp_path / "full", show_progress=False, vary=vary)
    run_sweep(cfg, ts, tmp_path / "two", workers=2, show_progress=False, vary=vary)
    cells = [tmp_path.joinpath(variant_name(vary[0], v), threshold_name(t)) for v in vary[1] for t in ts]
    rel = [c.relative_to(tmp_path) for c in cells]
    for r in rel:
        two, full = (tmp_path / d / r / "episodes.jsonl" for d in ("two", "full"))
        assert two.read_text() == full.read_text()
    shutil.copytree(tmp_path / "full", tmp_path / "part")
    f = tmp_path / "part" / rel[-1] / "episodes.jsonl"
    f.write_text("\n".join(f.read_text().splitlines()[:-1]) + "\n")  # one cell lost its last episode
    (tmp_path / "part" / rel[-1] / "summary.json").unlink()
    stats: dict = {}
    run_sweep(cfg, ts, tmp_path / "part", resume=True, show_progress=False, stats_out=stats, vary=vary)
    assert stats["episodes_run"] == 1
    for r in rel:
        for name in ("episodes.jsonl", "summary.json"):
            assert (tmp_path / "part" / r / name).read_text() == (tmp_path / "full" / r / name).read_text()
    from ans_debit.base.errors import UserError

    with pytest.raises(UserError, match="made with other settings: vary"):
        run_sweep(cfg, ts, tmp_path / "part", resume=True, show_progress=False, vary=(vary[0], [1.0, 3.0]))
    with pytest.raises(UserError, match="made with other settings: vary"):
        run_sweep(cfg, ts, tmp_path / "part", resume=True, show_progress=False)


def test_values_that_cannot_fork_run_one_after_another_and_say_so(tmp_path):
    cfg = make_cfg(**{**RAY_FAST, "episodes.num_episodes": 2, "env.max_steps": 60})
    stats: dict = {}
    key, values = "agent.switch.rule", ["first", "evidence"]
    run_sweep(cfg, [0.5], tmp_path / "sw", show_progress=False, stats_out=stats, vary=(key, values))
    assert not stats["values_forked"] and "evidence" in stats["values_why"], stats
    assert "one after another" in (tmp_path / "sw" / "sweep.md").read_text()
    _varied_lines_equal_independent(cfg, key, values, [0.5], tmp_path / "sw", tmp_path)
    stats = {}
    run_sweep(cfg, [0.5], tmp_path / "n", show_progress=False, stats_out=stats, vary=("episodes.num_episodes", [1, 2]))
    assert "chooses the episodes" in stats["values_why"]
    assert len((tmp_path / "n" / "episodes.num_episodes=1" / "T_0.50" / "episodes.jsonl").read_text().splitlines()) == 1


def test_the_counting_section_counts_uses_not_copies_and_a_shared_holder_cannot_swap():
    import dataclasses

    import torch

    from ans_debit.runs import forking

    cfg = forking.tracked_config(RunConfig(), "agent.switch.gate_m", 2.5)
    sw = cfg.agent.switch
    assert isinstance(sw, SwitchConfig) and repr(sw) == repr(SwitchConfig(gate_m=2.5))
    n0 = forking._Reads.n
    with forking._counting(True):
        sw2 = dataclasses.replace(sw, threshold=0.3)  # a copy: not a use
        _ = sw.stop_distance_m  # another field
    assert forking._Reads.n == n0
    assert sw2.gate_m == 2.5 and forking._is_tracked(sw2)  # (not counting here)
    with forking._counting(True):
        doubled = sw.gate_m * 2
    assert doubled == 5.0 and forking._Reads.n == n0 + 1
    with forking._counting(True):
        hash(sw2)  # hashing reads every field
    assert forking._Reads.n == n0 + 2

    class Holder:
        def __init__(self):
            self.mine = {"switch": sw}  # copied with the branch: swapped

    class Model(torch.nn.Module):
        def __init__(self, s):
            super().__init__()
            self.s = s

    h = Holder()
    new = forking.fork_with_value(h, [], "agent.switch.gate_m", 1.0)
    assert new.mine["switch"].gate_m == 1.0 and h.mine["switch"].gate_m == 2.5
    h.model = Model(sw)  # shared between branches: a copy would keep 2.5
    with pytest.raises(forking.CannotSwap):
        forking.fork_with_value(h, [h.model], "agent.switch.gate_m", 1.0)


def test_parse_vary_types_the_values_and_refuses_what_it_cannot_sweep():
    from ans_debit.base.errors import UserError
    from ans_debit.runs.sweep import parse_vary, variant_name

    assert parse_vary("agent.switch.stop_distance_m=0.25,0.5") == ("agent.switch.stop_distance_m", [0.25, 0.5])
    assert parse_vary("agent.switch.confirm_ratio=none,0.8")[1] == [None, 0.8]
    assert parse_vary("agent.initial_spin=false,true")[1] == [False, True]
    assert variant_name("agent.switch.confirm_ratio", None) == "agent.switch.confirm_ratio=null"
    for spec, msg in (
        ("agent.switch.threshold=0.3", "--thresholds"),
        ("agent.switch.gate=1", "unknown config key"),
        ("agent.switch=1", "is a section"),
        ("agent.switch.gate_m=1,,2", "none empty"),
        ("agent.switch.gate_m=1,1.0", "the same value"),
        ("agent.global_every_steps=1.5", "takes an integer"),
        ("gate", "KEY=V1,V2"),
        ("agent.debit.checkpoint=a/b.safetensors", "cannot name a folder"),
    ):
        with pytest.raises(UserError, match=msg):
            parse_vary(spec)
