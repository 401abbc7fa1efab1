import json
import os
import shutil
import subprocess
import sys

import pytest

from ans_debit.base.configtools import with_value
from ans_debit.runs.config import RunConfig
from ans_debit.runs.runner import run_episodes
from ans_debit.runs.sweep import parse_thresholds, run_sweep

KEYS = {
    "num_episodes": "episodes.num_episodes",
    "max_steps": "env.max_steps",
    "mapper": "agent.mapper",
    "pose": "agent.pose",
    "perception_noise": "agent.oracle.noise",
    "threshold": "agent.switch.threshold",
}


def make_cfg(**kw) -> RunConfig:
    cfg = RunConfig()
    for k, v in kw.items():
        cfg = with_value(cfg, KEYS.get(k, k), v)
    return cfg


FAST = dict(num_episodes=3, max_steps=60, mapper="gt", pose="gt")


def cli(*args):
    return subprocess.run([sys.executable, "-m", "ans_debit.cli", *args], capture_output=True, text=True, timeout=900)


def test_resume_gives_the_same_summary(tmp_path):
    cfg = make_cfg(**FAST)
    full = run_episodes(cfg, tmp_path / "full", show_progress=False)
    lines = (tmp_path / "full" / "episodes.jsonl").read_text().splitlines()
    # a killed run: one finished episode and a torn line
    part = tmp_path / "part"
    part.mkdir()
    shutil.copy(tmp_path / "full" / "config.json", part / "config.json")
    (part / "episodes.jsonl").write_text(lines[0] + "\n" + lines[1][:25])
    resumed = run_episodes(cfg, part, resume=True, show_progress=False)
    assert resumed == full
    assert (part / "episodes.jsonl").read_text().splitlines() == lines


def test_workers_give_identical_lines(tmp_path):
    cfg = make_cfg(**FAST)
    run_episodes(cfg, tmp_path / "one", show_progress=False)
    run_episodes(cfg, tmp_path / "two", workers=2, show_progress=False)
    assert (tmp_path / "one" / "episodes.jsonl").read_text() == (tmp_path / "two" / "episodes.jsonl").read_text()
    s = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert {"success_rate", "spl", "soft_spl", "distance_to_goal", "by_difficulty", "false_switch_rate"} <= set(s)
    rec = json.loads((tmp_path / "one" / "episodes.jsonl").read_text().splitlines()[0])
    assert "switch_step" in rec and "false_switch" in rec


def test_run_json_and_resume_mismatch(tmp_path):
    out = tmp_path / "r"
    p = cli(
        "run", "--episodes", "2", "--max-steps", "40", "--mapper", "gt", "--pose", "gt", "--out", str(out), "--json"
    )
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["episodes"] == 2 and {"success_rate", "spl", "soft_spl"} <= set(s)
    before = (out / "episodes.jsonl").read_text()
    p = cli(
        "run",
        "--episodes",
        "2",
        "--max-steps",
        "40",
        "--mapper",
        "depth",
        "--pose",
        "gt",
        "--out",
        str(out),
        "--resume",
    )
    assert p.returncode == 2 and 'agent.mapper is "gt" there, "depth" now' in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert (out / "episodes.jsonl").read_text() == before


@pytest.mark.parametrize(
    "args,msg",
    [
        (["run", "--threshold", "1.5", "--episodes", "1"], "outside [0, 1]"),
        (["run", "--split", "nope", "--episodes", "1"], "unknown split"),
        (["run", "--episodes-file", "missing.json.gz"], "does not exist"),
        (["run", "--mapper", "lidar", "--episodes", "1"], "unknown mapper 'lidar'"),
        (["run", "--episodes", "1", "--out", "/proc/ans-debit-no"], "cannot write"),
        (["sweep", "--thresholds", "0.5:x", "--episodes", "1"], "is not lo:hi:step"),
        (["sweep", "--thresholds", "0.2,1.4", "--episodes", "1"], "outside [0, 1]"),
        (["run", "--episodes", "1", "--workers", "2", "--rrd", "/tmp/x.rrd"], "one process"),
    ],
)
def test_bad_input_one_line(args, msg):
    p = cli(*args)
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("ans-debit: error:") and msg in last and "Traceback" not in p.stderr


def test_existing_run_directory_is_refused(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "episodes.jsonl").write_text("keep me\n")
    p = cli("run", "--episodes", "1", "--out", str(out))
    assert p.returncode == 2 and "--resume" in p.stderr
    assert (out / "episodes.jsonl").read_text() == "keep me\n"


def test_parse_thresholds():
    assert parse_thresholds("0.1:0.9:0.1") == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    assert parse_thresholds("0.2,0.5,0.8") == [0.2, 0.5, 0.8]


def test_sweep_writes_csv_md_png_and_resumes(tmp_path):
    cfg = make_cfg(num_episodes=2, max_steps=50, mapper="gt", pose="gt", perception_noise=0.5)
    rows = run_sweep(cfg, [0.3, 0.9], tmp_path / "sw", show_progress=False)
    assert [r["threshold"] for r in rows] == [0.3, 0.9]
    csv = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert csv[0].startswith("threshold,episodes,success_rate") and len(csv) == 3
    assert (tmp_path / "sw" / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert "| 0.30 |" in (tmp_path / "sw" / "sweep.md").read_text()
    mtime = os.path.getmtime(tmp_path / "sw" / "T_0.30" / "episodes.jsonl")
    again = run_sweep(cfg, [0.3, 0.9], tmp_path / "sw", resume=True, show_progress=False)
    assert again == rows and os.path.getmtime(tmp_path / "sw" / "T_0.30" / "episodes.jsonl") == mtime


def test_ctrl_c_writes_the_summary_so_far(tmp_path):
    import signal
    import time

    out = tmp_path / "r"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ans_debit.cli",
            "run",
            "--episodes",
            "40",
            "--mapper",
            "gt",
            "--pose",
            "gt",
            "--max-steps",
            "60",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    jsonl = out / "episodes.jsonl"
    t = time.time()
    while time.time() - t < 300 and not (jsonl.exists() and jsonl.read_text().count("\n") >= 2):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "interrupted" in err and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    n = len(jsonl.read_text().splitlines())
    assert 2 <= s["episodes"] == n < 40
