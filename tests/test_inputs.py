"""Inputs are validated where they enter: episode files, scenes, numeric options, sweep thresholds, the
gymnasium envs. Each CLI case: exit status 2, exactly one ``ans-debit: error:`` line, no traceback."""

import copy
import gzip
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
from ans_debit.sim.episode_checks import file_problems
from tests.test_rundir import assert_one_line_error, call, snapshot

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------- episode files
def _items(path) -> list[dict]:
    return json.loads(gzip.decompress(Path(path).read_bytes()))["episodes"]


def _write(tmp_path, items, name="eps.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps({"episodes": items}))
    return p


def _set(d, path, value):
    *head, last = path
    for k in head:
        d = d[k]
    d[last] = value


BAD_EPISODES = [
    ("nan-start", ["start_position"], [float("nan"), 0.0, 1.0], "start_position: [nan, 0.0, 1.0] is not 3 finite"),
    ("short-start", ["start_position"], [1.0, 0.0], "is not 3 finite numbers"),
    ("zero-rotation", ["start_rotation"], [0, 0, 0, 0], "start_rotation: [0, 0, 0, 0] has zero norm"),
    ("three-rotation", ["start_rotation"], [0, 0, 1], "start_rotation: [0, 0, 1] is not 4 finite numbers"),
    ("inf-goal-rotation", ["goals", 0, "rotation"], [0, float("inf"), 0, 1], "goals[0].rotation"),
    ("string-position", ["goals", 0, "position"], "here", "goals[0].position: 'here' is not 3 finite"),
    ("negative-geodesic", ["info", "geodesic_distance"], -2.0, "info.geodesic_distance: -2.0 is not a finite"),
    ("start-in-wall", ["start_position"], [0.05, 0.0, 0.05], "start_position: (0.05, 0.05) is"),
    ("start-on-another-floor", ["start_position", 1], 3.0, "y = 3.00 is +3.00 m from the scene's floor"),
    ("goal-outside", ["goals", 0, "position"], [500.0, 0.0, 3.0], "is outside the scene's bounds"),
    ("geodesic-mismatch", ["info", "geodesic_distance"], 40.0, "the file says 40.00 m, the scene gives"),
]


@pytest.mark.parametrize("name,path,value,msg", BAD_EPISODES, ids=[b[0] for b in BAD_EPISODES])
def test_a_bad_episode_file_stops_the_run_naming_file_episode_and_field(
    tmp_path, capsys, small_episode_file, name, path, value, msg
):
    items = _items(small_episode_file)
    _set(items[1], path, value)
    f = _write(tmp_path, items)
    code, _, err = call(capsys, "run", "--episodes-file", f, "--out", tmp_path / "r", "--max-steps", "2")
    assert_one_line_error(code, err, msg)
    assert f"{f}: episode s-1:" in err and not (tmp_path / "r").exists()


def test_duplicate_ids_task_mismatch_and_object_goals(tmp_path, capsys, small_episode_file):
    items = _items(small_episode_file)
    dup = copy.deepcopy(items)
    dup[2]["episode_id"] = dup[0]["episode_id"]
    code, _, err = call(capsys, "run", "--episodes-file", _write(tmp_path, dup), "--out", tmp_path / "r")
    assert_one_line_error(code, err, "episode s-0: episode_id: appears 2 times in scene 'procedural:v1/10000'")
    # ids may repeat across scenes (habitat's pointnav files do): not a problem
    _, probs = file_problems(ROOT / "tests/data/pointnav_gibson_v1_val_mini.json.gz", None)
    assert probs == []
    code, _, err = call(
        capsys, "run", "--episodes-file", small_episode_file, "--task", "instance_imagenav", "--out", tmp_path / "r"
    )
    assert_one_line_error(code, err, "run it with --task imagenav")
    inst = shipped_episodes("val", "instance_imagenav")[:3]
    from ans_debit.sim.episodes import write_episodes

    write_episodes(inst, tmp_path / "inst.json.gz")
    code, _, err = call(capsys, "run", "--episodes-file", tmp_path / "inst.json.gz", "--out", tmp_path / "r")
    assert_one_line_error(code, err, "run this file with --task instance_imagenav")
    raw = _items(tmp_path / "inst.json.gz")
    raw[0]["goals"][0]["object_id"] = 9999
    code, _, err = call(
        capsys,
        "run",
        "--episodes-file",
        _write(tmp_path, raw, "i.json"),
        "--task",
        "instance_imagenav",
        "--out",
        tmp_path / "r",
    )
    assert_one_line_error(code, err, "goals[0].object_id: scene 'procedural:v1/10000' has no object 9999")


def test_validate_lists_every_problem(tmp_path, capsys, small_episode_file):
    code, out, _ = call(capsys, "episodes", "validate", small_episode_file)
    assert code == 0 and out.strip().endswith("4 episodes read, 0 problems")
    items = _items(small_episode_file)
    items[0]["start_position"] = [float("nan"), 0, 0]
    items[1]["start_rotation"] = [0, 0, 0, 0]
    items[2]["info"]["geodesic_distance"] = 40.0
    items[3]["goals"][0]["position"] = [0.05, 0.0, 0.05]
    f = _write(tmp_path, items)
    code, out, _ = call(capsys, "episodes", "validate", f, "--json")
    rep = json.loads(out)
    assert code == 1 and rep["episodes"] == 2
    got = {(p["episode_id"], p["field"]) for p in rep["problems"]}
    assert got == {
        ("s-0", "start_position"),
        ("s-1", "start_rotation"),
        ("s-2", "info.geodesic_distance"),
        ("s-3", "goals[0].position"),
    }
    code, out, _ = call(capsys, "episodes", "validate", f)
    assert code == 1 and len(out.strip().splitlines()) == 5 and out.strip().endswith("4 problems")


def test_shipped_episodes_pass_their_own_checks():
    from ans_debit.sim.episode_checks import scene_problems
    from ans_debit.sim.scenes import load_scene

    for task in ("imagenav", "instance_imagenav"):
        eps = [e for e in shipped_episodes("val", task) if e.scene_id == "procedural:v1/10000"]
        assert eps and scene_problems(eps, task, load_scene) == []


# -------------------------------------------------------------------------------------------- scenes
def _obj(tmp_path, name, verts, faces) -> Path:
    p = tmp_path / name
    p.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in verts) + "".join(f"f {a} {b} {c}\n" for a, b, c in faces))
    return p


def _ros(tmp_path, yaml_text, image=True) -> Path:
    img = np.full((40, 40), 254, np.uint8)
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    if image is True:
        cv2.imwrite(str(tmp_path / "map.pgm"), img)
    elif image == "garbage":
        (tmp_path / "map.pgm").write_text("not an image")
    p = tmp_path / "map.yaml"
    p.write_text(yaml_text)
    return p


FLOOR = [(0, 0, 0), (6, 0, 0), (6, 0, 6), (0, 0, 6)]
SCENE_CASES = [
    (
        "nan-vertex",
        lambda t: _obj(t, "nan.obj", FLOOR + [(1, "nan", 1)], [(1, 3, 2), (1, 4, 3), (1, 2, 5)]),
        "non-finite vertex coordinates",
    ),
    (
        "no-floor",
        lambda t: _obj(t, "wall.obj", [(0, 0, 0), (4, 0, 0), (4, 2, 0), (0, 2, 0)], [(1, 2, 3), (1, 3, 4)]),
        "no upward-facing surface",
    ),
    (
        "no-navigable-area",
        lambda t: _obj(t, "tiny.obj", [(0, 0, 0), (0.15, 0, 0), (0.15, 0, 0.15), (0, 0, 0.15)], [(1, 3, 2), (1, 4, 3)]),
        "has no navigable area",
    ),
    (
        "ros-negative-resolution",
        lambda t: _ros(t, "image: map.pgm\nresolution: -0.05\norigin: [0, 0, 0]\n"),
        "resolution -0.05 must be positive",
    ),
    (
        "ros-zero-resolution",
        lambda t: _ros(t, "image: map.pgm\nresolution: 0\norigin: [0, 0, 0]\n"),
        "resolution 0 must be positive",
    ),
    (
        "ros-text-resolution",
        lambda t: _ros(t, "image: map.pgm\nresolution: fine\norigin: [0, 0, 0]\n"),
        "'resolution' must be a number, not 'fine'",
    ),
    (
        "ros-bad-origin",
        lambda t: _ros(t, "image: map.pgm\nresolution: 0.05\norigin: [0]\n"),
        "origin must be [x, y, yaw]",
    ),
    (
        "ros-nan-origin",
        lambda t: _ros(t, "image: map.pgm\nresolution: 0.05\norigin: [.nan, 0, 0]\n"),
        "'origin[0]' must be finite",
    ),
    (
        "ros-missing-image",
        lambda t: _ros(t, "image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"),
        "does not exist",
    ),
    (
        "ros-unreadable-image",
        lambda t: _ros(t, "image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "garbage"),
        "could not read the map image",
    ),
    (
        "ros-thresholds",
        lambda t: _ros(t, "image: map.pgm\nresolution: 0.05\norigin: [0,0,0]\nfree_thresh: 0.9\n"),
        "free_thresh < occupied_thresh",
    ),
]


@pytest.mark.parametrize("name,make,msg", SCENE_CASES, ids=[c[0] for c in SCENE_CASES])
def test_unusable_scenes_are_one_line_errors(tmp_path, capsys, name, make, msg):
    scene = make(tmp_path)
    code, _, err = call(capsys, "sim", "view", "--scene", scene, "--out", tmp_path / "v.png", "--views", "1")
    assert_one_line_error(code, err, msg)
    assert not (tmp_path / "v.png").exists()


def test_a_negative_resolution_never_mirrors_the_map(tmp_path):
    from ans_debit.sim.meshio import SceneLoadError, load_ros_map

    p = _ros(tmp_path, "image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    ok = load_ros_map(p)
    assert ok.bounds[0][0] >= -1e-6  # x grows to the right from the origin
    p.write_text("image: map.pgm\nresolution: -0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(SceneLoadError, match="must be positive"):
        load_ros_map(p)


# ---------------------------------------------------------------------------------- numeric options
NUMERIC = [
    (["run", "--seed", "-1"], "argument --seed: -1 is outside [0,"),
    (["run", "--seed", "1.5"], "'1.5' is not an integer"),
    (["run", "--workers", "0"], "argument --workers: 0 is outside [1, 256]"),
    (["run", "--episodes", "0"], "argument --episodes: 0 is outside"),
    (["run", "--max-steps", "0"], "argument --max-steps: 0 is outside"),
    (["run", "--odometry-noise", "-0.5"], "argument --odometry-noise: -0.5 is outside [0, 100]"),
    (["run", "--perception-noise", "nan"], "'nan' is not a finite number"),
    (["run", "--threshold", "inf"], "'inf' is not a finite number"),
    (["sweep", "--thresholds", "0.5", "--workers", "-2"], "argument --workers"),
    (["sim", "view", "--scene", "procedural:v1/1", "--out", "x.png", "--views", "0"], "--views: 0 is outside [1, 64]"),
    (["sim", "view", "--scene", "procedural:v1/1", "--out", "x.png", "--size", "4"], "--size: 4 is outside"),
    (["sim", "view", "--scene", "procedural:v1/1", "--out", "x.png", "--scale", "0"], "--scale: 0 is outside (0,"),
    (["sim", "view", "--scene", "procedural:v1/1", "--out", "x.png", "--scale", "-1"], "--scale"),
    (["sim", "view", "--scene", "procedural:v1/1", "--out", "x.png", "--start", "1,2"], "not three finite numbers"),
    (["sim", "view", "--scene", "procedural:v1/1", "--out", "x.png", "--start", "1,nan,2"], "three finite numbers"),
    (
        ["episodes", "generate", "--scene", "procedural:v1/1", "--n", "0", "--seed", "0", "--out", "x.json.gz"],
        "--n: 0 is outside",
    ),
    (
        ["episodes", "generate", "--scene", "procedural:v1/1", "--n", "2", "--seed", "-3", "--out", "x.json.gz"],
        "--seed: -3 is outside",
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
            "x.json.gz",
            "--bins",
            "easy,huge",
        ],
        "unknown difficulty bin 'huge'",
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
            "x.json.gz",
            "--bins",
            ",",
        ],
        "names no difficulty bin",
    ),
    (["episodes", "make-split", "--split", "val", "--scenes", "0", "--out", "x.json.gz"], "--scenes: 0 is outside"),
    (["episodes", "make-split", "--split", "val", "--per-bin", "-1", "--out", "x.json.gz"], "--per-bin"),
    (["episodes", "make-split", "--out", "x.json.gz"], "give either --split val|test or --scene-ids LIST"),
    (["episodes", "make-split", "--split", "val", "--scene-ids", "procedural:v1/1", "--out", "x.json.gz"], "either"),
    (
        ["episodes", "make-split", "--scene-ids", "procedural:v1/9-3", "--out", "x.json.gz"],
        "'procedural:v1/9-3' is not",
    ),
    (["episodes", "make-split", "--scene-ids", "room.glb", "--out", "x.json.gz"], "'room.glb' is not a procedural"),
    (["episodes", "make-split", "--scene-ids", "procedural:v1/4,procedural:v1/3-5", "--out", "x.json.gz"], "twice"),
    (["bench", "planner", "--repeats", "0"], "--repeats: 0 is outside"),
    (["bench", "sim", "--batch", "0"], "--batch: 0 is outside"),
    (["bench", "sim", "--seconds", "0"], "--seconds: 0 is outside (0,"),
    (["bench", "agent", "--episodes", "0"], "--episodes: 0 is outside"),
    (["run", "--split", "nope"], "unknown split 'nope'"),
    (["run", "--mapper", "lidar"], "unknown mapper 'lidar'; choose one of depth, learned, gt"),
    (["run", "--perception", "dino"], "unknown perception 'dino'; choose one of oracle, none, matching, debit"),
    (["run", "--set", "agent.switch.gate_m=-1"], "'agent.switch.gate_m' = -1.0 must be greater than 0"),
    (["run", "--set", "episodes.count=3"], "is recorded by the runner"),
    (["run", "--bogus-flag"], "unrecognized arguments: --bogus-flag"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
]


@pytest.mark.parametrize("args,msg", NUMERIC, ids=[" ".join(a[:3]) + " " + a[-1] for a, _ in NUMERIC])
def test_numeric_and_choice_options_are_checked_by_the_parser(tmp_path, capsys, monkeypatch, args, msg):
    monkeypatch.chdir(tmp_path)
    t = time.time()
    code, _, err = call(capsys, *args)
    assert_one_line_error(code, err, msg)
    assert time.time() - t < 30 and list(tmp_path.iterdir()) == []


def test_an_unwritable_generate_output_fails_before_the_work(capsys):
    t = time.time()
    code, _, err = call(
        capsys,
        "episodes",
        "generate",
        "--scene",
        "procedural:v1/3",
        "--n",
        "500",
        "--seed",
        "0",
        "--out",
        "/proc/eps.json.gz",
    )
    assert_one_line_error(code, err, "cannot write '/proc/eps.json.gz'")
    assert time.time() - t < 5  # nothing was generated first


def test_ctrl_c_stops_generate_cleanly(tmp_path):
    out = tmp_path / "eps.json.gz"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ans_debit.cli",
            "episodes",
            "generate",
            "--scene",
            "procedural:v1/10000",
            "--n",
            "5000",
            "--seed",
            "0",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    time.sleep(8)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


# -------------------------------------------------------------------------------------------- sweeps
@pytest.mark.parametrize(
    "spec,msg",
    [
        ("0.5,0.5", "lists T = 0.5 twice"),
        ("0.9:0.1:0.1", "the range is empty (lo 0.9 > hi 0.1)"),
        ("0.1:0.9:0", "the step must be positive"),
        ("0:1:0.0001", "gives 10001 thresholds; at most 1000"),
        ("0.1:0.9", "is not lo:hi:step"),
        ("0.5,nan", "is not lo:hi:step"),
        ("0.2,1.4", "thresholds 1.4 are outside [0, 1]"),
        ("0.3,0.30000001", "are closer than 1e-6"),
    ],
)
def test_bad_sweep_thresholds_are_explained(tmp_path, capsys, spec, msg):
    code, _, err = call(capsys, "sweep", "--thresholds", spec, "--episodes", "1", "--out", tmp_path / "s")
    assert_one_line_error(code, err, msg)
    assert not (tmp_path / "s").exists()


def test_thresholds_that_look_alike_get_their_own_runs(tmp_path, capsys):
    code, out, err = call(
        capsys,
        "sweep",
        "--thresholds",
        "0.501,0.504",
        "--episodes",
        "1",
        "--max-steps",
        "2",
        "--mapper",
        "gt",
        "--pose",
        "gt",
        "--out",
        tmp_path / "s",
        "--json",
    )
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "s").iterdir() if p.is_dir()) == ["T_0.501", "T_0.504"]
    for name, t in (("T_0.501", 0.501), ("T_0.504", 0.504)):
        cfg = json.loads((tmp_path / "s" / name / "config.json").read_text())
        assert cfg["agent"]["switch"]["threshold"] == t
    before = snapshot(tmp_path / "s")
    code, _, err = call(
        capsys,
        "sweep",
        "--thresholds",
        "0.501,0.6",
        "--episodes",
        "1",
        "--max-steps",
        "2",
        "--mapper",
        "gt",
        "--pose",
        "gt",
        "--out",
        tmp_path / "s",
        "--resume",
    )
    assert_one_line_error(code, err, "thresholds is [0.501, 0.504] there, [0.501, 0.6] now")
    assert snapshot(tmp_path / "s") == before


# ------------------------------------------------------------------------------------- gymnasium
@pytest.fixture(scope="module")
def env():
    return ImageNavEnv(episodes=shipped_episodes("val")[:2])


@pytest.mark.parametrize("action", [1.0, np.float64(2.0), True, np.bool_(True), "1", None, [1]])
def test_actions_must_be_integers(env, action):
    env.reset(seed=0, options={"episode_index": 0})
    with pytest.raises(TypeError, match="is not an integer action"):
        env.step(action)


@pytest.mark.parametrize("action", [np.int64(2), np.int32(3), 1, np.array(2)])
def test_integer_actions_of_any_kind_work(env, action):
    env.reset(seed=0, options={"episode_index": 0})
    env.step(action)


def test_out_of_range_actions_and_step_after_termination(env):
    env.reset(seed=0, options={"episode_index": 0})
    with pytest.raises(ValueError, match="not in Discrete"):
        env.step(7)
    *_, term, _, _ = env.step(0)
    assert term
    with pytest.raises(RuntimeError, match="has terminated"):
        env.step(1)
    env.reset(seed=0, options={"episode_index": 1})
    env.step(1)


@pytest.mark.parametrize(
    "options,err,msg",
    [
        ({"episode_id": 0}, ValueError, "unknown reset option"),
        ({"episode_index": 5}, ValueError, "outside this env's 2 episodes"),
        ({"episode_index": -1}, ValueError, "outside"),
        ({"episode_index": 1.0}, TypeError, "must be an int"),
        ({"episode_index": True}, TypeError, "must be an int"),
        ({"episode": "val-1"}, TypeError, "must be an Episode"),
        ("episode_index=0", TypeError, "must be a dict"),
    ],
)
def test_reset_options_are_validated(env, options, err, msg):
    with pytest.raises(err, match=msg):
        env.reset(seed=0, options=options)
