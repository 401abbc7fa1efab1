"""The out-of-distribution report (ans_debit.runs.generalization, ``eval generalization``): scene sets, one drawing of
episodes per set, every arm on the same episodes and seeds, the report's rows against the runs' own lines, the
re-run of one chosen episode (``--episode-ids``) as in the full run, and the evaluator's per-frame patch IoU."""

import json
from pathlib import Path

import numpy as np
import pytest

from ans_debit.base.errors import UserError
from ans_debit.cli import main
from ans_debit.runs.config import RunConfig
from ans_debit.runs.generalization import OOD_SEEDS, parse_arms, parse_scene_sets, run_report
from ans_debit.sim.scenes import split_of
from tests.test_rundir import assert_one_line_error, call

ROOM = Path(__file__).parent / "data" / "simple_room.glb"


def test_scene_sets_from_the_command_line(tmp_path):
    ood, one, room = parse_scene_sets(f"ood, procedural:v1/7, {ROOM}", up="z", scale=2.0)
    assert ood.kind == "procedural" and len(ood.scenes) == 14 and ood.name == "procedural-v1-50000-50013"
    assert ood.scenes[0] == f"procedural:v1/{OOD_SEEDS[0]}" and ood.scenes[-1] == f"procedural:v1/{OOD_SEEDS[1]}"
    assert {split_of(int(s.rsplit("/", 1)[1])) for s in ood.scenes} == {"unassigned"}  # outside every split
    assert one.scenes == ("procedural:v1/7",) and (one.up, one.scale) == ("y", 1.0)
    assert room.kind == "mesh" and room.name == "simple_room" and (room.up, room.scale) == ("z", 2.0)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for d in "ab":
        (tmp_path / d / "map.yaml").write_text("image: map.pgm\n")
    a, b = parse_scene_sets(f"{tmp_path}/a/map.yaml,{tmp_path}/b/map.yaml")
    assert a.kind == b.kind == "floorplan" and {a.name, b.name} == {"map-1", "map-2"}
    for text, msg in (
        ("procedural:v1/9-3", "not a procedural scene or range"),
        ("procedural:v7/3", "not a procedural scene or range"),
        ("scene.txt", "neither a procedural set"),
        (str(tmp_path / "none.glb"), "does not exist"),
        (" , ", "names no scene set"),
    ):
        with pytest.raises(UserError, match=msg):
            parse_scene_sets(text)
    assert parse_arms("default,truemap") == ["default", "truemap"]
    with pytest.raises(UserError, match="not a comma list"):
        parse_arms("default,nope")


def _lines(run: Path) -> dict:
    return {r["episode_id"]: r for r in map(json.loads, (run / "episodes.jsonl").read_text().splitlines())}


def test_the_report_runs_every_arm_on_the_same_episodes_and_continues(tmp_path):
    from ans_debit.base.configtools import with_value

    cfg = with_value(RunConfig(), "env.max_steps", 30)
    sets = parse_scene_sets("procedural:v1/50003")
    out = tmp_path / "rep"
    report = run_report(cfg, sets, ["depth-truepose", "truemap"], out, episodes=2, per_bin=1, show_progress=False)
    folder = out / "procedural-v1-50003"
    eps = json.loads(__import__("gzip").decompress((folder / "episodes.json.gz").read_bytes()))["episodes"]
    assert len(eps) == 3 and all(e["scene_id"] == "procedural:v1/50003" for e in eps)  # one a bin
    a, b = _lines(folder / "depth-truepose"), _lines(folder / "truemap")
    assert a.keys() == b.keys() and len(a) == 2
    for k in a:  # the same episodes with the same starts; the components differ
        assert a[k]["index"] == b[k]["index"] and a[k]["start_geodesic_distance"] == b[k]["start_geodesic_distance"]
    cfg_a = json.loads((folder / "depth-truepose" / "config.json").read_text())["agent"]
    assert (cfg_a["mapper"], cfg_a["pose"], cfg_a["perception"]) == ("depth", "gt", "oracle")
    rows = {r["arm"]: r for r in report["rows"]}
    for arm, run in (("depth-truepose", a), ("truemap", b)):  # the rows are the runs' own figures
        assert rows[arm]["episodes"] == 2
        assert rows[arm]["success_rate"] == np.mean([r["success"] for r in run.values()])
        assert rows[arm]["failed_ids"] == [
            k for k, r in sorted(run.items(), key=lambda kv: kv[1]["index"]) if not r["success"]
        ]
    assert rows["truemap"]["map_obstacle_iou"] == 1.0
    share = rows["depth-truepose"]["sr_share_of_truemap"]
    assert (
        share is None
        if rows["truemap"]["success_rate"] == 0
        else share == pytest.approx(rows["depth-truepose"]["success_rate"] / rows["truemap"]["success_rate"])
    )
    md = (out / "report.md").read_text()
    assert "| procedural-v1-50003 | truemap | 2 |" in md and (out / "report.png").stat().st_size > 10_000
    # the same call again runs nothing and gives the same report; other drawing settings are refused
    before = (folder / "truemap" / "episodes.jsonl").read_text()
    again = run_report(cfg, sets, ["depth-truepose", "truemap"], out, episodes=2, per_bin=1, show_progress=False)
    assert again["rows"] == report["rows"] and (folder / "truemap" / "episodes.jsonl").read_text() == before
    with pytest.raises(UserError, match="drawn with other settings"):
        run_report(cfg, sets, ["truemap"], out, episodes=2, per_bin=2, show_progress=False)


def test_an_episode_chosen_by_id_reruns_as_in_the_full_run(tmp_path, capsys):
    args = ["run", "--episodes", "3", "--perception", "oracle", "--mapper", "gt", "--pose", "gt", "--max-steps", "40"]
    assert call(capsys, *args, "--out", tmp_path / "full")[0] == 0
    full = _lines(tmp_path / "full")
    third = next(k for k, r in full.items() if r["index"] == 2)
    assert call(capsys, *args, "--episode-ids", third, "--out", tmp_path / "one")[0] == 0
    one = (tmp_path / "one" / "episodes.jsonl").read_text().splitlines()
    assert len(one) == 1 and json.loads(one[0]) == full[third]  # index 2, its seed, its line
    code, _, err = call(capsys, *args, "--episode-ids", "nope", "--out", tmp_path / "bad")
    assert_one_line_error(code, err, "'nope' is not among the 3 selected episodes")
    assert not (tmp_path / "bad").exists()


def test_a_mesh_scale_reaches_the_scene():
    from ans_debit.base.configtools import with_value
    from ans_debit.runs.runner import new_env

    cfg = with_value(RunConfig(), "episodes.scale", 2.5)
    assert new_env(cfg).scale == 2.5
    code = main(["config", "--set", "episodes.scale=0"])
    assert code == 2


class _Agent:
    def __init__(self, ego):
        self.last_ego, self.last_pose, self.pitch_deg = ego, None, 0.0


def test_the_tracker_scores_the_agents_patch_against_the_visible_label():
    """Against a hand count: the label itself scores 1, an empty patch 0, half the label's obstacles 0.5."""
    from ans_debit.runs.evaluation import FRAME_EVERY, Tracker
    from ans_debit.runs.runner import new_env
    from ans_debit.sim.occupancy_labels import occupancy_label
    from mapping.projection import EgoMap

    cfg = RunConfig()
    env = new_env(cfg)
    from ans_debit.sim.envs import shipped_episodes

    obs, _ = env.reset(seed=0, options={"episode": shipped_episodes("val")[0]})
    label = occupancy_label(env.grid, obs["depth"], env.camera_to_world(), cfg.env.camera.hfov_deg, "visible")
    obst = np.argwhere(label.obstacle > 0.5)
    assert len(obst) > 10
    half = label.obstacle.copy()
    half[tuple(obst[: len(obst) // 2].T)] = 0  # half the obstacles dropped: IoU = kept / all
    expected = (len(obst) - len(obst) // 2) / len(obst)
    for ego, want in (
        (label, (1.0, 1.0)),
        (EgoMap(np.zeros_like(label.obstacle), np.zeros_like(label.explored)), (0.0, 0.0)),
        (EgoMap(half, label.explored), (expected, 1.0)),
    ):
        t = Tracker(cfg)
        for step in range(FRAME_EVERY + 1):  # scored at steps 0 and FRAME_EVERY only
            t.before_act(env, obs)
            t.after_act(_Agent(ego), step)
        assert len(t.frame_iou["explored"]) == 2
        assert (np.mean(t.frame_iou["obstacle"]), np.mean(t.frame_iou["explored"])) == pytest.approx(want)


def test_a_sweep_of_chosen_episodes_runs_only_them_with_their_seeds(tmp_path):
    from ans_debit.base.configtools import with_value
    from ans_debit.runs.runner import run_episodes
    from ans_debit.runs.sweep import run_sweep

    cfg = RunConfig()
    for k, v in (
        ("episodes.num_episodes", 3),
        ("env.max_steps", 25),
        ("agent.perception", "oracle"),
        ("agent.mapper", "gt"),
        ("agent.pose", "gt"),
        ("agent.switch.threshold", 0.7),
    ):
        cfg = with_value(cfg, k, v)
    run_episodes(cfg, tmp_path / "full", show_progress=False)
    full = _lines(tmp_path / "full")
    second = next(k for k, r in full.items() if r["index"] == 1)
    run_sweep(with_value(cfg, "episodes.ids", second), [0.3, 0.7], tmp_path / "sw", show_progress=False)
    lines = (tmp_path / "sw" / "T_0.70" / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0]) == full[second]
    assert len((tmp_path / "sw" / "T_0.30" / "episodes.jsonl").read_text().splitlines()) == 1
