"""Seeding and resume bookkeeping at unit level (no episodes run): the per-episode seed, the execution
order, the strict reading of episodes.jsonl and the config check."""

import json

import numpy as np
import pytest

from ans_debit.base.configtools import apply_override, to_dict
from ans_debit.base.errors import UserError
from ans_debit.base.rundir import RECORD_KEYS, dumps, read_records
from ans_debit.runs.config import RunConfig
from ans_debit.runs.runner import _check_config_file, _execution_order, _is_empty, _prepare, episode_seed
from ans_debit.sim.episodes import Episode


def ep(i, scene):
    return Episode(f"e{i}", scene, [0.0, 0.0, 0.0], [0, 0, 0, 1], [1.0, 0.0, 1.0], [0, 0, 0, 1], 2.0)


EPS = [ep(0, "a"), ep(1, "b"), ep(2, "a"), ep(3, "c"), ep(4, "b")]


def line(i, **kw):
    r = {k: 0.0 for k in RECORD_KEYS}
    r.update(index=i, episode_id=EPS[i].episode_id, scene_id=EPS[i].scene_id, steps=3, **kw)
    return json.dumps(r)


def test_episode_seed_depends_on_seed_and_index_only():
    assert episode_seed(0, 1) == episode_seed(0, 1)
    seeds = {episode_seed(s, i) for s in range(4) for i in range(50)}
    assert len(seeds) == 200
    assert episode_seed(0, 1) != episode_seed(1, 0)
    assert episode_seed(3, 7) == int(np.random.SeedSequence([3, 7]).generate_state(1)[0])
    assert 0 <= episode_seed(2**40, 10**6) < 2**32


def test_execution_order_is_by_first_scene_then_index_and_skips_done():
    order = _execution_order(EPS, set())
    assert [i for i, _ in order] == [0, 2, 1, 4, 3]
    assert [i for i, _ in _execution_order(EPS, {0, 4})] == [2, 1, 3]
    assert _execution_order(EPS, set(range(5))) == []


def test_read_records_accepts_good_files_and_repairs_only_a_torn_tail(tmp_path):
    p = tmp_path / "episodes.jsonl"
    assert read_records(p, EPS) == ([], False)
    p.write_text(line(0) + "\n" + line(2) + "\n")
    recs, rewrite = read_records(p, EPS)
    assert [r["index"] for r in recs] == [0, 2] and not rewrite
    p.write_text(line(0) + "\n" + line(2)[:-5])
    recs, rewrite = read_records(p, EPS)
    assert [r["index"] for r in recs] == [0] and rewrite
    p.write_text(line(0) + "\n" + line(2))  # complete but no newline: kept, file rewritten to end it
    recs, rewrite = read_records(p, EPS)
    assert [r["index"] for r in recs] == [0, 2] and rewrite
    p.write_text("")
    assert read_records(p, EPS) == ([], False)


@pytest.mark.parametrize(
    "text,msg",
    [
        (line(0) + "\n{\n" + line(1) + "\n", "line 2 is not a valid episode record"),
        (line(0)[:-5] + "\n" + line(1) + "\n", "line 1 is not a valid episode record"),
        ("[]\n", "line 1 is not a valid episode record"),
        (json.dumps({"index": 0}) + "\n", "line 1 is not a valid episode record"),
        (line(1) + "\n" + line(1) + "\n", "line 2 repeats episode index 1 (first on line 1)"),
        (line(0).replace('"index": 0', '"index": 5') + "\n", "episode index 5 is not one of this run's 5"),
        (line(0).replace('"index": 0', '"index": -1') + "\n", "episode index -1 is not one of"),
        (line(0).replace('"index": 0', '"index": true') + "\n", "episode index True is not one of"),
        (line(0).replace('"index": 0', '"index": 0.0') + "\n", "episode index 0.0 is not one of"),
        (line(0).replace('"e0"', '"zz"') + "\n", "episode 0 is 'zz' in 'a', but this run's episode 0 is 'e0' in 'a'"),
        (line(0).replace('"e0"', '"aa"') + "\n", "episode 0 is 'aa' in 'a'"),
        (line(0).replace('"scene_id": "a"', '"scene_id": "q"') + "\n", "is 'e0' in 'q'"),
        (line(0).replace('"scene_id": "a"', '"scene_id": "A"') + "\n", "is 'e0' in 'A'"),
        (line(0).replace('"index": 0', '"index": 99') + "\n", "episode index 99 is not one of"),
        (line(0) + "\n{bad\n" + line(1), "line 2 is not a valid episode record"),  # and a torn-looking tail
        (line(0) + "\n\n", "line 2 is not a valid episode record"),
    ],
)
def test_read_records_refuses_damage(tmp_path, text, msg):
    p = tmp_path / "episodes.jsonl"
    p.write_text(text)
    with pytest.raises(UserError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        read_records(p, EPS)
    assert p.read_text() == text


def test_a_torn_tail_after_many_lines_is_still_dropped(tmp_path):
    many = [ep(i, f"s{i % 7}") for i in range(400)]
    lines = []
    for i in range(300):
        r = {k: 0.0 for k in RECORD_KEYS}
        r.update(index=i, episode_id=many[i].episode_id, scene_id=many[i].scene_id)
        lines.append(json.dumps(r))
    p = tmp_path / "episodes.jsonl"
    p.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:10])
    recs, rewrite = read_records(p, many)
    assert len(recs) == 299 and rewrite


def test_unreadable_episode_files_are_user_errors(tmp_path):
    p = tmp_path / "episodes.jsonl"
    p.write_bytes(b"\xff\xfe not utf-8\n")
    with pytest.raises(UserError, match="cannot read"):
        read_records(p, EPS)
    p.unlink()
    p.mkdir()
    with pytest.raises(UserError, match="cannot read"):
        read_records(p, EPS)


def test_check_config_file(tmp_path):
    p = tmp_path / "config.json"
    cfg = RunConfig()
    p.write_text(dumps(to_dict(cfg)))
    _check_config_file(p, cfg)  # identical: fine
    with pytest.raises(UserError, match="agent.switch.gate_m is 1.5 there, 2.0 now"):
        _check_config_file(p, apply_override(cfg, "agent.switch.gate_m=2"))
    with pytest.raises(UserError, match="seed is 0 there, 4 now"):
        _check_config_file(p, apply_override(apply_override(cfg, "seed=4"), "env.max_steps=7"))
    p.write_text("{not json")
    with pytest.raises(UserError, match="is not a readable config"):
        _check_config_file(p, cfg)
    p.write_text(json.dumps({"version": 1}))
    with pytest.raises(UserError, match="config version 1"):
        _check_config_file(p, cfg)


def test_prepare_writes_the_config_once_and_refuses_a_full_directory(tmp_path):
    cfg = RunConfig()
    d = tmp_path / "run"
    d.mkdir()
    assert _prepare(d, cfg, EPS, resume=False) == []
    assert json.loads((d / "config.json").read_text()) == to_dict(cfg)
    with pytest.raises(UserError, match="already exists"):
        _prepare(d, cfg, EPS, resume=False)
    (d / "episodes.jsonl").write_text(line(3) + "\n" + line(1)[:9])
    recs = _prepare(d, cfg, EPS, resume=True)
    assert [r["index"] for r in recs] == [3] and (d / "episodes.jsonl").read_text() == dumps(json.loads(line(3))) + "\n"
    (d / "config.json").unlink()
    with pytest.raises(UserError, match="no config.json"):
        _prepare(d, cfg, EPS, resume=True)


def test_a_run_directory_is_empty_only_without_files_other_than_its_lock(tmp_path):
    assert _is_empty(tmp_path / "new")  # not there yet
    d = tmp_path / "out"
    d.mkdir()
    assert _is_empty(d)
    (d / ".lock").write_text("")
    assert _is_empty(d)  # a lock left by an earlier run holds nothing
    for name in (".gitkeep", "-notes", "episodes.jsonl", "zz"):  # names sorting before and after ".lock"
        f = d / name
        f.write_text("x")
        assert not _is_empty(d), name
        f.unlink()
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="is a file, not a run directory"):
        _is_empty(tmp_path / "file")
