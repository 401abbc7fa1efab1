import json
import subprocess
import sys

import pytest

from ans_debit.cli import main

REAL = "tests/data/pointnav_gibson_v1_val_mini.json.gz"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ans_debit.cli", *args], capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize(
    "args",
    [
        [],
        ["run"],
        ["sim"],
        ["sim", "view"],
        ["bench"],
        ["bench", "sim"],
        ["episodes"],
        ["episodes", "generate"],
        ["episodes", "info"],
        ["episodes", "make-split"],
    ],
)
def test_help_everywhere(args, capsys):
    with pytest.raises(SystemExit) as e:
        main([*args, "--help"])
    assert e.value.code == 0
    assert "usage: ans-debit" in capsys.readouterr().out


def test_episodes_generate_and_info(tmp_path, capsys):
    out = tmp_path / "eps.json.gz"
    assert (
        main(["episodes", "generate", "--scene", "procedural:v1/10000", "--n", "6", "--seed", "1", "--out", str(out)])
        == 0
    )
    capsys.readouterr()
    assert main(["episodes", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["count"] == 6 and info["difficulty"] == {"easy": 2, "hard": 2, "medium": 2}
    assert set(info["geodesic_distance_m"]) == {"min", "mean", "median", "max"}


def test_episodes_info_on_real_file(capsys):
    assert main(["episodes", "info", REAL, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["count"] == 30 and info["num_scenes"] == 3


def test_generate_on_a_mesh_with_up_axis(tmp_path, capsys):
    out = tmp_path / "room.json.gz"
    assert (
        main(
            [
                "episodes",
                "generate",
                "--scene",
                "tests/data/simple_room.glb",
                "--up",
                "z",
                "--n",
                "3",
                "--seed",
                "0",
                "--out",
                str(out),
            ]
        )
        == 0
    )


def test_sim_view_writes_png(tmp_path):
    out = tmp_path / "scene.png"
    assert (
        main(["sim", "view", "--scene", "procedural:v1/10000", "--out", str(out), "--views", "4", "--size", "96"]) == 0
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def test_run_writes_run_directory(tmp_path):
    out = tmp_path / "run"
    p = run_cli("run", "--episodes", "3", "--max-steps", "80", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["episodes"] == 3 and {"success_rate", "spl", "soft_spl"} <= set(summary)
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 3 and all("spl" in json.loads(x) for x in lines)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["episodes"]["num_episodes"] == 3 and cfg["episodes"]["count"] == 3 and cfg["episodes"]["set_size"] == 420
    assert (out / "summary.md").read_text().startswith("# Run summary")
    # (the same run again gives identical lines: test_rundir's default-config determinism test)
    # an existing run directory is refused and left as it was
    before = (out / "episodes.jsonl").read_text()
    p3 = run_cli("run", "--episodes", "3", "--out", str(out))
    assert p3.returncode == 2 and "already exists" in p3.stderr and "Traceback" not in p3.stderr
    assert (out / "episodes.jsonl").read_text() == before


@pytest.mark.parametrize(
    "args,msg",
    [
        (["episodes", "info", "missing.json.gz"], "does not exist"),
        (
            [
                "episodes",
                "generate",
                "--scene",
                "procedural:v1/x",
                "--n",
                "2",
                "--seed",
                "0",
                "--out",
                "/tmp/x.json.gz",
            ],
            "non-negative integer",
        ),
        (
            ["episodes", "generate", "--scene", "nowhere.glb", "--n", "2", "--seed", "0", "--out", "/tmp/x.json.gz"],
            "neither a procedural id",
        ),
        (
            [
                "episodes",
                "generate",
                "--scene",
                "procedural:v1/1",
                "--n",
                "2",
                "--seed",
                "0",
                "--out",
                "/no/such/dir/x.json.gz",
            ],
            "does not exist",
        ),
        (["run", "--split", "bogus", "--episodes", "1"], "unknown split"),
        (
            ["run", "--episodes-file", REAL, "--episodes", "1", "--out", "/tmp/ans-debit-test-real"],
            "neither a procedural id",
        ),
        (["sim", "view", "--scene", "tests/data/PROVENANCE.md", "--out", "/tmp/x.png"], "suffix"),
        (["sweep", "--thresholds", "0.5", "--vary", "agent.switch.threshold=0.2,0.4"], "swept by --thresholds"),
        (["sweep", "--thresholds", "0.5", "--vary", "agent.switch.gate_m=1", "--vary", "seed=1,2"], "one --vary"),
        (["sweep", "--thresholds", "0.5", "--vary", "agent.global_every_steps=10,ten"], "takes an integer"),
    ],
)
def test_user_errors_are_one_line(args, msg, tmp_path):
    import shutil

    shutil.rmtree("/tmp/ans-debit-test-real", ignore_errors=True)
    p = run_cli(*args)
    assert p.returncode == 2, p.stderr
    err = p.stderr.strip().splitlines()
    assert err[-1].startswith("ans-debit: error:") and msg in err[-1] and "Traceback" not in p.stderr


def test_bench_sim_json():
    p = run_cli("bench", "sim", "--seconds", "0.3", "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["frames_per_s"] > 0 and res["resolution"] == [112, 112] and "machine" in res
    assert res["time_split_ms_per_frame"]["embree_cast_one_thread"] > 0 and res["frames_per_s_bound_all_cores"] > 0


def test_bench_agent_times_the_shipped_encoder_with_and_without_the_goal_cache(capsys):
    code = main(
        [
            "bench", "agent", "--episodes", "1", "--max-steps", "6", "--perception", "debit", "--json",
            "--batch-episodes", "1,2", "--batch-max-steps", "5",
        ]
    )  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    lock = out["lockstep_default_pipeline"]
    assert lock["episodes"] == 2 and set(lock["by_k"]) == {"1", "2"}
    assert lock["by_k"]["2"]["records_identical_to_first_k"] is True
    assert lock["by_k"]["1"]["steps"] == lock["by_k"]["2"]["steps"] == 10
    res = out["agent_steps_per_s"]
    cached, uncached = (
        res["depth_map_odometry_pose_shipped_cached_goal"],
        res["depth_map_odometry_pose_shipped_uncached_goal"],
    )
    assert cached["steps"] == uncached["steps"] > 0  # the same episode either way
    assert cached["encoder_ms_per_step"] > 0 and uncached["encoder_ms_per_step"] > 0
    assert res["shipped_goal_cache_speedup_on_the_encoder"] == round(
        uncached["encoder_ms_per_step"] / cached["encoder_ms_per_step"], 2
    )
    assert "encoder_ms_per_step" not in res["gt_map_gt_pose_oracle"]


def test_the_default_goal_detector_is_the_shipped_encoder():
    from ans_debit.agent.components import DebitPerception
    from ans_debit.agent.config import AgentConfig, DebitPerceptionConfig
    from perception.checkpoints import SHIPPED, load

    assert AgentConfig().perception == "debit" and AgentConfig().debit.checkpoint is None
    p = DebitPerception(DebitPerceptionConfig())
    ref = load(SHIPPED)
    for (k, a), b in zip(p.model.state_dict().items(), ref.state_dict().values()):
        assert a.dtype == b.dtype and bool((a == b).all()), k
