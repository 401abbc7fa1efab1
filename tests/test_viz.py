import subprocess
import sys
from pathlib import Path

RERUN = str(Path(sys.executable).with_name("rerun"))


def _record(tmp_path, *flags) -> Path:
    """Run one episode with ``flags`` and a recording; the .rrd's path."""
    rrd = tmp_path / "run.rrd"
    argv = [sys.executable, "-m", "ans_debit.cli", "run", "--episodes", "1", *flags]
    p = subprocess.run(
        [*argv, "--out", str(tmp_path / "r"), "--rrd", str(rrd)], capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stderr
    return rrd


def test_recording_verifies_and_holds_the_timeline_entities(tmp_path):
    rrd = _record(tmp_path, "--max-steps", "45", "--mapper", "gt", "--pose", "gt")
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
        "true_map/image",
        "true_map/true_path",
        "true_map/believed_path",
    ):
        assert path in out, path


def test_the_true_map_panel_holds_the_scene_and_the_two_paths(tmp_path):
    """Read back: the true map is logged once per map size (the truth does not change), the paths every step,
    and with the true pose the believed path is the true one."""
    from rerun.chunk import RrdReader

    rrd = _record(tmp_path, "--max-steps", "30", "--mapper", "depth", "--pose", "gt", "--perception", "none")
    rows: dict = {}
    for ch in RrdReader(str(rrd)).stream():
        if ch.entity_path.startswith("/true_map/"):
            b = ch.to_record_batch()
            col = [n for n in b.schema.names if n.endswith(("buffer", "strips"))]
            if col:
                rows.setdefault(ch.entity_path, []).extend(v for v in b.column(col[0]).to_pylist() if v is not None)
    assert len(rows["/true_map/image"]) == 1
    assert len(rows["/true_map/true_path"]) == len(rows["/true_map/believed_path"]) == 30
    assert rows["/true_map/true_path"][-1] == rows["/true_map/believed_path"][-1]


def test_only_viz_imports_rerun_at_runtime():
    code = (
        "import sys; import ans_debit.runner, ans_debit.agent, ans_debit.envs, mapping.global_map, planning.fmm;"
        "print('rerun' in sys.modules)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.stdout.strip() == "False"
