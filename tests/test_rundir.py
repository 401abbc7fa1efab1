"""A run directory that never lies: one writer, strict resume, signals, strict JSON, episode selection,
disk errors. CLI cases check the exit status, exactly one ``ans-debit: error:`` line on stderr, no
traceback, and that the files already in the run directory are byte-identical afterwards."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from ans_debit.base.rundir import RunLock
from ans_debit.cli import main

ROOT = Path(__file__).resolve().parents[1]
RERUN = str(Path(sys.executable).with_name("rerun"))
BASE = ["--mapper", "gt", "--pose", "gt", "--max-steps", "30"]


def call(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, msg, status=2):
    lines = err.strip().splitlines()
    assert code == status, err
    assert len(lines) == 1 and lines[0].startswith("ans-debit: error:"), err
    assert msg in lines[0], lines[0]
    assert "Traceback" not in err


def snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def strict_loads(text: str):
    def bad(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=bad)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """An uninterrupted 3-episode run: the reference for every resumed one."""
    out = tmp_path_factory.mktemp("full") / "run"
    assert main(["run", "--episodes", "3", *BASE, "--out", str(out), "--json"]) == 0
    return out


def summary_of(d: Path) -> dict:
    return strict_loads((d / "summary.json").read_text())


def _partial(full_run: Path, tmp_path: Path, text_of) -> Path:
    part = tmp_path / "part"
    part.mkdir()
    shutil.copy(full_run / "config.json", part / "config.json")
    lines = (full_run / "episodes.jsonl").read_text().splitlines()
    (part / "episodes.jsonl").write_text(text_of(lines))
    return part


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(lambda ls: ls[0] + "\n" + ls[1][:25], id="torn-last-line"),
        pytest.param(lambda ls: ls[0] + "\n" + ls[1], id="last-line-without-newline"),
        pytest.param(lambda ls: "", id="empty"),
        pytest.param(lambda ls: ls[2] + "\n", id="out-of-order"),
    ],
)
def test_resume_ends_with_the_uninterrupted_summary(full_run, tmp_path, capsys, damage):
    part = _partial(full_run, tmp_path, damage)
    code, out, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", part, "--resume", "--json")
    assert code == 0, err
    assert strict_loads(out) == {k: v for k, v in summary_of(full_run).items() if k != "config"}
    assert summary_of(part) == summary_of(full_run)
    got = sorted((part / "episodes.jsonl").read_text().splitlines())
    assert got == sorted((full_run / "episodes.jsonl").read_text().splitlines())  # nothing counted twice
    assert not (part / ".lock").exists()


def _foreign(ls):
    rec = json.loads(ls[1])
    rec["episode_id"] = "test-20000-1"
    return ls[0] + "\n" + json.dumps(rec) + "\n"


def _index(ls, i):
    rec = json.loads(ls[0])
    rec["index"] = i
    return json.dumps(rec) + "\n"


@pytest.mark.parametrize(
    "damage,msg",
    [
        (lambda ls: ls[0] + "\n{not json\n" + ls[1] + "\n", "line 2 is not a valid episode record"),
        (lambda ls: ls[0] + "\n[1, 2]\n" + ls[1] + "\n", "line 2 is not a valid episode record"),
        (lambda ls: ls[0] + "\n\n" + ls[1] + "\n", "line 2 is not a valid episode record"),
        (lambda ls: ls[0] + "\n" + ls[0] + "\n", "line 2 repeats episode index 0 (first on line 1)"),
        (lambda ls: _index(ls, 99), "line 1: episode index 99 is not one of this run's 3 episodes"),
        (lambda ls: _index(ls, "0"), "episode index '0' is not one of"),
        (_foreign, "line 2: episode 1 is 'test-20000-1'"),
    ],
    ids=["corrupt", "not-a-record", "blank", "duplicate", "unknown-index", "string-index", "foreign"],
)
def test_resume_refuses_a_damaged_episodes_file(full_run, tmp_path, capsys, damage, msg):
    part = _partial(full_run, tmp_path, damage)
    before = snapshot(part)
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", part, "--resume")
    assert_one_line_error(code, err, msg)
    assert snapshot(part) == before


@pytest.mark.parametrize(
    "extra,msg",
    [
        (["--mapper", "depth"], 'agent.mapper is "gt" there, "depth" now'),
        (["--set", "agent.switch.gate_m=1.0"], "agent.switch.gate_m is 1.5 there, 1.0 now"),
        (["--seed", "1"], "seed is 0 there, 1 now"),
        (["--set", "env.odometry.noise_level=0.5"], "env.odometry.noise_level is 1.0 there, 0.5 now"),
        (["--episodes", "2"], "episodes.num_episodes is 3 there, 2 now"),
    ],
)
def test_resume_refuses_another_config_naming_the_first_key(full_run, tmp_path, capsys, extra, msg):
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    before = snapshot(run)
    args = ["run", "--episodes", "3", *BASE, *extra, "--out", run, "--resume"]
    code, _, err = call(capsys, *args)
    assert_one_line_error(code, err, msg)
    assert snapshot(run) == before


def test_a_run_written_before_a_setting_existed_resumes_with_its_old_value(full_run, tmp_path, capsys):
    """config.ADDED_KEYS: a run directory from before ``agent.debit.range_calibration`` existed continues
    while the setting keeps the value those runs went with, and is refused when it is changed."""
    from ans_debit.runs.config import ADDED_KEYS

    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    cfg = json.loads((run / "config.json").read_text())
    for key in ADDED_KEYS:  # keys of any depth (env.mipmaps, agent.debit.range_calibration, ...)
        *parents, name = key.split(".")
        node = cfg
        for p in parents:
            node = node[p]
        del node[name]
    (run / "config.json").write_text(json.dumps(cfg, indent=2) + "\n")
    (run / "summary.json").unlink()
    # a setting whose default has changed since (agent.map.fusion: max then, logodds now) must be given the
    # old value; without it the resume is refused, in one line, and nothing is touched
    from ans_debit.base.configtools import get_value
    from ans_debit.runs.config import RunConfig

    changed = [k for k, v in ADDED_KEYS.items() if get_value(RunConfig(), k) != v]
    assert {"agent.map.fusion", "agent.planner.approach_unreachable"} <= set(changed)
    before = snapshot(run)
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", run, "--resume")
    assert_one_line_error(code, err, 'is "<missing>" there')
    assert any(f'{k} is "<missing>" there' in err for k in changed), err
    # given the old values of all the others, it names the one left
    others = [a for k in changed if k != "agent.map.fusion" for a in ("--set", f"{k}={ADDED_KEYS[k]}")]
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, *others, "--out", run, "--resume")
    assert_one_line_error(code, err, 'agent.map.fusion is "<missing>" there, "logodds" now')
    assert snapshot(run) == before
    old = [a for k in changed for a in ("--set", f"{k}={ADDED_KEYS[k]}")]
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, *old, "--out", run, "--resume")
    assert code == 0, err
    got, want = summary_of(run), summary_of(full_run)
    assert got.pop("config")["agent"]["map"]["fusion"] == "max"  # the summary states the settings given
    want.pop("config")
    assert got == want
    assert (run / "episodes.jsonl").read_text() == (full_run / "episodes.jsonl").read_text()
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"kind": "ans-debit range calibration", "version": 1, "knots": [[1, 1], [2, 2]]}))
    before = snapshot(run)
    args = [
        "run",
        "--episodes",
        "3",
        *BASE,
        *old,
        "--set",
        f"agent.debit.range_calibration={cal}",
        "--out",
        run,
        "--resume",
    ]
    code, _, err = call(capsys, *args)
    assert_one_line_error(code, err, 'agent.debit.range_calibration is "<missing>" there')
    assert snapshot(run) == before


def test_resume_refuses_a_changed_episode_file_at_the_same_path(tmp_path, capsys, small_episode_file):
    eps = tmp_path / "eps.json.gz"
    shutil.copy(small_episode_file, eps)
    run = tmp_path / "run"
    assert call(capsys, "run", "--episodes-file", eps, "--episodes", "1", *BASE, "--out", run)[0] == 0
    from ans_debit.sim.episodes import read_episodes, write_episodes

    e = read_episodes(eps)
    e[-1].goal_rotation = [0.0, 1.0, 0.0, 0.0]  # not among the selected episode: only the set hash changes
    write_episodes(e, eps)
    before = snapshot(run)
    code, _, err = call(capsys, "run", "--episodes-file", eps, "--episodes", "1", *BASE, "--out", run, "--resume")
    assert_one_line_error(code, err, "episodes.set_sha256")
    assert snapshot(run) == before


def test_resume_refuses_an_old_config_and_a_missing_one(full_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    (run / "config.json").write_text(json.dumps({"agent": "ans", "mapper": "gt"}))
    before = snapshot(run)
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", run, "--resume")
    assert_one_line_error(code, err, "config version 1")
    (run / "config.json").unlink()
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", run, "--resume")
    assert_one_line_error(code, err, "has episodes.jsonl but no config.json")
    assert snapshot(run) == {k: v for k, v in before.items() if k != "config.json"}


def test_a_second_writer_is_refused_and_a_killed_one_leaves_no_stale_lock(full_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    with RunLock(run):
        before = snapshot(run)
        code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", run, "--resume")
        assert_one_line_error(code, err, f"is in use by another ans-debit process (pid {os.getpid()})")
        assert snapshot(run) == before
    assert not (run / ".lock").exists()
    # a holder killed with SIGKILL: the kernel drops its lock, the next writer takes over
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"from ans_debit.base.rundir import RunLock; import time\nwith RunLock({str(run)!r}):\n"
            "    print('locked', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert holder.stdout.readline().strip() == "locked"
    holder.send_signal(signal.SIGKILL)
    holder.wait(30)
    assert (run / ".lock").exists()  # the file stays, the lock does not
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", run, "--resume")
    assert code == 0, err


def _block_stop_signals():
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


def _start(args, cwd=ROOT, new_session=False, env=None, blocked=False):
    return subprocess.Popen(
        [sys.executable, "-m", "ans_debit.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        start_new_session=new_session,
        env=env,
        # started as a parent that forked from a thread blocking them would start it (the mask is inherited)
        preexec_fn=_block_stop_signals if blocked else None,
    )


def _wait_lines(path: Path, n: int, proc, timeout=300):
    t = time.time()
    while time.time() - t < timeout and proc.poll() is None:
        if path.exists() and path.read_text().count("\n") >= n:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} did not reach {n} lines")


@pytest.mark.parametrize("sig,status,blocked", [(signal.SIGTERM, 143, False), (signal.SIGINT, 130, True)])
def test_a_signal_writes_the_summary_closes_the_recording_and_resume_finishes(full_run, tmp_path, sig, status, blocked):
    run, rrd = tmp_path / "run", tmp_path / "rec"
    p = _start(["run", "--episodes", "3", *BASE, "--out", run, "--rrd", rrd], blocked=blocked)
    _wait_lines(run / "episodes.jsonl", 1, p)
    p.send_signal(signal.SIGSTOP)  # held still, so that the signal surely lands before the last episode ends
    before = (run / "episodes.jsonl").read_text().count("\n")
    assert before < 3, "the run finished before it could be stopped"
    p.send_signal(sig)
    p.send_signal(signal.SIGCONT)
    out, err = p.communicate(timeout=120)
    lines = (run / "episodes.jsonl").read_text().count("\n")
    assert p.returncode == status and "interrupted" in err and "Traceback" not in err, (p.returncode, lines, out, err)
    s = summary_of(run)
    n = len((run / "episodes.jsonl").read_text().splitlines())
    assert 1 <= s["episodes"] == n < 3
    files = sorted(rrd.glob("episode-*.rrd"))
    v = subprocess.run([RERUN, "rrd", "verify", *map(str, files)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr  # the episode cut short is a readable recording too
    done = {json.loads(line)["index"] for line in (run / "episodes.jsonl").read_text().splitlines()}
    kept = {i: (rrd / f"episode-{i:03d}.rrd").read_bytes() for i in done}
    p = _start(["run", "--episodes", "3", *BASE, "--out", run, "--rrd", rrd, "--resume", "--json"])
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert summary_of(run) == summary_of(full_run)
    assert {i: (rrd / f"episode-{i:03d}.rrd").read_bytes() for i in done} == kept  # finished episodes stay
    files = sorted(rrd.glob("episode-*.rrd"))
    assert [f.name for f in files] == ["episode-000.rrd", "episode-001.rrd", "episode-002.rrd"]
    v = subprocess.run([RERUN, "rrd", "verify", *map(str, files)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    rows = [json.loads(line) for line in (rrd / "index.jsonl").read_text().splitlines()]
    assert sorted(r["index"] for r in rows) == [0, 1, 2]  # one index line per finished episode, none twice


@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_whose_exception_a_library_swallows_still_stops_the_run(tmp_path, capsys, monkeypatch, sig, status):
    """The handler's exception can surface inside a library callback that eats it; a second signal is
    ignored while stopping, so the run itself must notice at the next episode boundary."""
    from ans_debit.runs import runner

    real = runner.run_one

    def swallowing(cfg, index, ep, recorder=None):
        rec = real(cfg, index, ep, recorder)
        if index == 0:
            try:
                os.kill(os.getpid(), sig)
                time.sleep(1.0)  # the handler runs here and its exception is swallowed
            except BaseException:  # noqa: BLE001 - what a careless callback does
                pass
        return rec

    monkeypatch.setattr(runner, "run_one", swallowing)
    code, _, err = call(capsys, "run", "--episodes", "3", *BASE, "--out", tmp_path / "run")
    assert code == status and "Traceback" not in err, err
    assert summary_of(tmp_path / "run")["episodes"] == 1


def test_json_output_is_strict_with_null_for_missing_values(tmp_path, capsys):
    code, out, err = call(
        capsys, "run", "--episodes", "2", *BASE, "--threshold", "1.0", "--out", tmp_path / "r", "--json"
    )
    assert code == 0, err
    s = strict_loads(out)
    assert s["mean_switch_step"] is None and s["false_switch_rate"] is None and s["switched_fraction"] == 0.0
    strict_loads((tmp_path / "r" / "summary.json").read_text())
    for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines():
        assert strict_loads(line)["switch_step"] is None


def test_a_few_episodes_span_the_difficulty_bins_and_scenes(tmp_path, capsys):
    code, out, err = call(
        capsys,
        "run",
        "--episodes",
        "6",
        "--mapper",
        "gt",
        "--pose",
        "gt",
        "--max-steps",
        "2",
        "--out",
        tmp_path / "r",
        "--json",
    )
    assert code == 0, err
    recs = [json.loads(x) for x in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()]
    assert Counter(r["difficulty"] for r in recs) == {"easy": 2, "medium": 2, "hard": 2}
    assert len({r["scene_id"] for r in recs}) == 6
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())["episodes"]
    assert cfg["count"] == 6 and cfg["set_size"] == 420 and len(cfg["set_sha256"]) == 64


def test_more_episodes_than_the_set_is_an_error_naming_the_size(tmp_path, capsys, small_episode_file):
    code, _, err = call(capsys, "run", "--episodes", "421", "--out", tmp_path / "r")
    assert_one_line_error(code, err, "holds (420); ask for at most 420")
    code, _, err = call(
        capsys, "run", "--episodes-file", small_episode_file, "--episodes", "9", "--out", tmp_path / "r"
    )
    assert_one_line_error(code, err, "holds (4)")
    assert not (tmp_path / "r").exists()


FAULT = """
import builtins, errno, os, sys
real_open = builtins.open
def fake_open(path, mode="r", *a, **k):
    f = real_open(path, mode, *a, **k)
    if "w" in mode or "a" in mode:
        name = os.path.basename(str(path))
        if name.endswith({target!r}):
            class Full:
                def __init__(s, f): s.f = f
                def write(s, data):
                    raise OSError(errno.ENOSPC, "No space left on device")
                def __getattr__(s, n): return getattr(s.f, n)
                def __enter__(s): return s
                def __exit__(s, *e): s.f.close()
            return Full(f)
    return f
builtins.open = fake_open
from ans_debit.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(
    "target,msg",
    [
        ("summary.json.tmp", "cannot write"),
        ("config.json.tmp", "cannot write"),
        ("episodes.jsonl", "continue with --resume"),
    ],
)
def test_disk_full_is_a_one_line_error_and_leaves_no_tmp(tmp_path, target, msg):
    run = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-c", FAULT.format(target=target), "run", "--episodes", "2", *BASE, "--out", str(run)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert_one_line_error(p.returncode, p.stderr, msg)
    assert "No space left on device" in p.stderr
    assert not list(run.rglob("*.tmp")) and not (run / ".lock").exists()


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--out", "/proc/ans-debit-no"], "cannot write to run directory"),
        (["--rrd", "/proc/ans-debit-no"], "cannot write the recording folder"),
        (["--rrd", "/tmp/run.rrd"], "takes a folder"),
    ],
)
def test_unwritable_outputs_are_one_line_errors(tmp_path, capsys, args, msg):
    a = ["run", "--episodes", "1", *BASE, *args]
    if "--out" not in args:
        a += ["--out", tmp_path / "r"]
    code, _, err = call(capsys, *a)
    assert_one_line_error(code, err, msg)


def test_an_existing_recording_is_not_overwritten(tmp_path, capsys):
    rrd = tmp_path / "keep"
    rrd.mkdir()
    (rrd / "episode-000.rrd").write_bytes(b"precious")
    code, _, err = call(capsys, "run", "--episodes", "1", *BASE, "--out", tmp_path / "r", "--rrd", rrd)
    assert_one_line_error(code, err, "already holds a recording")
    assert (rrd / "episode-000.rrd").read_bytes() == b"precious" and not (tmp_path / "r").exists()
    f = tmp_path / "file"
    f.write_bytes(b"precious")
    code, _, err = call(capsys, "run", "--episodes", "1", *BASE, "--out", tmp_path / "r", "--rrd", f)
    assert_one_line_error(code, err, "takes a folder")
    assert f.read_bytes() == b"precious"


DEFAULT = ["--episodes", "3", "--max-steps", "50"]  # learned mapper, corrected pose, DEBiT, LoCoBot noise


def test_the_default_config_is_deterministic_across_workers_and_a_real_ctrl_c(tmp_path, capsys):
    """Same seed and config: identical episode lines with one worker, two workers, and Ctrl-C + --resume;
    every random stream (actuation and odometry noise) comes from (seed, episode index)."""
    assert call(capsys, "run", *DEFAULT, "--out", tmp_path / "one")[0] == 0
    cfg = json.loads((tmp_path / "one" / "config.json").read_text())
    assert cfg["agent"]["mapper"] == "learned" and cfg["agent"]["pose"] == "corrected"
    assert cfg["env"]["odometry"]["noise_level"] > 0 and cfg["env"]["odometry"]["model"] == "locobot"
    lines = (tmp_path / "one" / "episodes.jsonl").read_text()
    assert call(capsys, "run", *DEFAULT, "--workers", "2", "--out", tmp_path / "two")[0] == 0
    assert (tmp_path / "two" / "episodes.jsonl").read_text() == lines
    run = tmp_path / "stopped"
    p = _start(["run", *DEFAULT, "--out", run])
    _wait_lines(run / "episodes.jsonl", 1, p)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=120)
    assert p.returncode == 130 and len((run / "episodes.jsonl").read_text().splitlines()) < 3
    code, _, err = call(capsys, "run", *DEFAULT, "--out", run, "--resume")
    assert code == 0, err
    assert (run / "episodes.jsonl").read_text() == lines
    assert summary_of(run) == summary_of(tmp_path / "one")
    # and the seed matters
    assert call(capsys, "run", *DEFAULT, "--seed", "1", "--out", tmp_path / "seed1")[0] == 0
    assert (tmp_path / "seed1" / "episodes.jsonl").read_text() != lines


def test_ctrl_c_works_even_when_started_with_sigint_ignored(tmp_path):
    """A background job of a non-interactive shell starts with SIGINT ignored; Ctrl-C must still stop the
    run with its summary."""
    run = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "ans_debit.cli", "run", "--episodes", "3", *BASE, "--out", str(run)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    _wait_lines(run / "episodes.jsonl", 1, p)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "interrupted" in err
    assert summary_of(run)["episodes"] >= 1


def test_sigterm_to_the_whole_process_group_with_workers_stops_cleanly_and_resumes(tmp_path, capsys):
    """`kill -TERM -PGID` (a service manager, a batch scheduler) reaches the worker processes too: the
    run still stops with its summary (multiprocessing.Pool hung here) and --resume finishes it."""
    # three workers for four episodes: the first to finish takes the fourth, the next to finish waits for work,
    # holding Pool's shared lock; the fourth episode keeps the run going well past the first line (with three
    # episodes on three workers, all three could end within the poll's 0.1 s and the run exit before the kill)
    args = [
        "run",
        "--episodes",
        "4",
        "--mapper",
        "gt",
        "--pose",
        "gt",
        "--max-steps",
        "300",
        "--perception",
        "oracle",
        "--workers",
        "3",
    ]
    run = tmp_path / "run"
    p = _start([*args, "--out", run], new_session=True)
    _wait_lines(run / "episodes.jsonl", 1, p)
    os.killpg(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and "interrupted" in err and "Traceback" not in err, err
    assert 1 <= summary_of(run)["episodes"] < 4
    assert call(capsys, *args, "--out", run, "--resume")[0] == 0
    assert call(capsys, *args, "--out", tmp_path / "full")[0] == 0
    assert summary_of(run) == summary_of(tmp_path / "full")


def _worker_pids(run_pid: int) -> list[int]:
    """The episode workers of the run process ``run_pid``: the children of its fork server."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                raw = (d / "stat").read_text()
            except OSError:
                continue
            parent[int(d.name)] = int(raw[raw.rindex(")") + 2 :].split()[1])
    servers = [
        p for p, pp in parent.items() if pp == run_pid and b"forkserver" in Path(f"/proc/{p}/cmdline").read_bytes()
    ]
    return sorted(p for p, pp in parent.items() if pp in servers)


def test_a_worker_killed_or_stopped_mid_run_ends_it_in_one_line_and_resume_finishes(tmp_path, capsys):
    """The watchdog: a worker that dies (SIGKILL) or stops answering (SIGSTOP) mid-episode ends the run within
    the limit with one line naming the episode and the way on; the finished episodes stay, and --resume (itself
    stopped once) finishes the run to the summary of an uninterrupted one."""
    args = ["run", "--episodes", "8", "--mapper", "depth", "--pose", "gt", "--max-steps", "80"]
    args += ["--perception", "oracle", "--workers", "2"]
    run, env = tmp_path / "run", {**os.environ, "ANS_DEBIT_WORKER_STALL_S": "4"}
    before = 0
    for sig, says, resume in (
        (signal.SIGKILL, "was killed by signal 9", []),
        (signal.SIGSTOP, "made no progress", ["--resume"]),
    ):
        p = _start([*args, "--out", run, *resume], env=env)
        _wait_lines(run / "episodes.jsonl", before + 1, p)
        workers = _worker_pids(p.pid)
        assert len(workers) == 2, workers
        os.kill(workers[0], sig)  # slot 0 (started first): it wrote the first new line and has episodes ahead
        t = time.time()
        _, err = p.communicate(timeout=60)
        waited = time.time() - t
        assert_one_line_error(p.returncode, err, says, status=1)
        assert "running episode" in err and "--resume" in err and str(run) in err
        assert waited < (15 if sig == signal.SIGKILL else 4 + 30), waited
        done = summary_of(run)["episodes"]
        assert before < done < 8 and len((run / "episodes.jsonl").read_text().splitlines()) == done
        before = done
    assert call(capsys, *args, "--out", run, "--resume")[0] == 0
    assert call(capsys, *args[:-2], "--out", tmp_path / "full")[0] == 0
    assert summary_of(run) == summary_of(tmp_path / "full")
