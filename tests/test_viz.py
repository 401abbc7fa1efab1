import subprocess
import sys
from pathlib import Path

RERUN = str(Path(sys.executable).with_name("rerun"))


def test_recording_verifies_and_holds_the_timeline_entities(tmp_path):
    rrd = tmp_path / "run.rrd"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "ans_debit.cli",
            "run",
            "--episodes",
            "1",
            "--max-steps",
            "45",
            "--mapper",
            "gt",
            "--pose",
            "gt",
            "--out",
            str(tmp_path / "r"),
            "--rrd",
            str(rrd),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    v = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    out = subprocess.run([RERUN, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120).stdout
    for path in (
        "world/scene",
        "world/agent/camera/rgb",
        "world/agent/camera",
        "world/trajectory",
        "goal/image",
        "map/image",
        "map/trajectory",
        "map/short_term_goal",
        "map/path",
        "map/frontiers",
        "map/goal_estimate",
        "plots/visibility",
        "plots/threshold",
        "log/mode",
        "log/action",
    ):
        assert path in out, path


def test_only_viz_imports_rerun_at_runtime():
    code = (
        "import sys; import ans_debit.runner, ans_debit.agent, ans_debit.envs, mapping.global_map, planning.fmm;"
        "print('rerun' in sys.modules)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.stdout.strip() == "False"
