import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from viz.mapview import CLASSES, PALETTE

RERUN = str(Path(sys.executable).with_name("rerun"))


def _record(tmp_path, *flags, episodes=1) -> Path:
    """Run ``episodes`` episodes with ``flags`` and a recording; the recording folder."""
    rec = tmp_path / "rec"
    argv = [sys.executable, "-m", "ans_debit.cli", "run", "--episodes", str(episodes), *flags]
    p = subprocess.run(
        [*argv, "--out", str(tmp_path / "r"), "--rrd", str(rec)], capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stderr
    return rec


def _rows(rrd: Path) -> dict:
    """entity path -> [(step or None, {column: value})] for every row of a recording."""
    from rerun.chunk import RrdReader

    out: dict = {}
    for ch in RrdReader(str(rrd)).stream():
        b = ch.to_record_batch()
        b = b.select([n for n in b.schema.names if n != "log_time"])  # wall clock: not read here
        for row in b.to_pylist():
            out.setdefault(ch.entity_path, []).append((row.get("step"), row))
    return out


@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    return _record(tmp, "--max-steps", "45", "--mapper", "depth", "--pose", "gt", episodes=2)


def test_each_episode_is_its_own_verified_recording_with_the_timeline_entities(two_episodes):
    files = sorted(two_episodes.glob("episode-*.rrd"))
    assert [f.name for f in files] == ["episode-000.rrd", "episode-001.rrd"]
    v = subprocess.run([RERUN, "rrd", "verify", *map(str, files)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    ids = set()
    for f in files:
        rows = _rows(f)
        for path in (
            "/episode",
            "/world/scene",
            "/world/goal",
            "/world/agent",
            "/world/agent_base",
            "/world/agent/camera",
            "/world/agent/camera/rgb",
            "/world/trajectory/p000",
            "/goal/image",
            "/map",
            "/map/trajectory/p000",
            "/map/agent",
            "/map/goal",
            "/map/short_term_goal",
            "/map/path",
            "/true_map/image",
            "/true_map/true_path/p000",
            "/true_map/believed_path/p000",
            "/plots/visibility/v",
            "/plots/visibility/T",
            "/plots/distance/planner_target_m",
            "/plots/distance/goal_geodesic_m",
            "/mode",
            "/log/step",
            "/log/episode",
        ):
            assert path in rows, (f.name, path)
        # each episode's own step timeline, from 0, one step a row
        steps = sorted(s for s, _ in rows["/world/agent"])
        assert steps == list(range(45)), f.name
        names = [r["RecordingInfo:name"][0] for _, r in rows["/__properties"] if r.get("RecordingInfo:name")]
        assert names[-1].startswith(f"ep {int(f.stem[-3:]):03d} val-") and names[-1].endswith(("success", "failure"))
        ids.add(names[-1])
    assert len(ids) == 2
    index = [json.loads(line) for line in (two_episodes / "index.jsonl").read_text().splitlines()]
    assert [r["file"] for r in index] == ["episode-000.rrd", "episode-001.rrd"]
    assert all(r["bytes"] == (two_episodes / r["file"]).stat().st_size for r in index)
    readme = (two_episodes / "README.md").read_text()
    assert "episode-001.rrd" in readme and "rerun " in readme


def test_the_map_palette_is_static_and_the_map_is_logged_in_changed_tiles(two_episodes):
    rows = _rows(two_episodes / "episode-000.rrd")
    for root in ("/map", "/true_map"):
        ctx = [r for s, r in rows[root] if r.get("AnnotationContext:context")]
        assert len(ctx) == 1 and ctx[0] is not None and rows[root][0][0] is None  # static: no step
        classes = {c["class_id"]: c for c in ctx[0]["AnnotationContext:context"][0]}
        for i, name in enumerate(CLASSES):
            info = classes[i]["class_description"]["info"]
            assert info["label"] == name
            rgba = info["color"]
            assert ((rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255) == PALETTE[name]
    # the agent's map: tiles of 2 m on the map's grid (40 cells, + 2 of overlap), logged when they change
    tiles = {p: v for p, v in rows.items() if p.startswith("/map/tiles/")}
    assert len(tiles) >= 16  # at least the 8 m x 8 m window
    logs, offsets = 0, {}
    for path, entries in tiles.items():
        i, j = int(path[-7:-4]), int(path[-3:])
        images = [(s, r) for s, r in entries if r.get("SegmentationImage:buffer")]
        assert images, path
        for _, r in images:
            fmt = r["SegmentationImage:format"][0]
            assert fmt["width"] <= 42 and fmt["height"] <= 42
            buf = np.frombuffer(bytes(r["SegmentationImage:buffer"][0]), np.uint8)
            assert buf.size == fmt["width"] * fmt["height"] and buf.max() < len(CLASSES)
        # never the same tile twice in a row, unless it was cleared between (it left the window and came back)
        seq = [
            "clear" if r.get("Clear:is_recursive") is not None else bytes(r["SegmentationImage:buffer"][0])
            for _, r in sorted(entries, key=lambda e: e[0])
            if r.get("Clear:is_recursive") is not None or r.get("SegmentationImage:buffer")
        ]
        assert all(a != b or a == "clear" for a, b in zip(seq, seq[1:])), path
        logs += len(images)
        for s, r in entries:
            if r.get("Transform3D:translation"):
                tx, ty, _ = r["Transform3D:translation"][0]
                offsets.setdefault(s, []).append((j * 40 - tx, i * 40 - ty))  # = the crop's (c0, r0)
    assert logs < 0.5 * 45 * len(tiles)  # far fewer than every tile at every step
    for s, o in offsets.items():  # every tile placed by the same crop origin
        assert len(set(o)) == 1, (s, set(o))
    # the tiles as the viewer composes them at the last step: the agent's arrow (in the same crop
    # coordinates) stands on a visited cell
    last = 44
    canvas = np.full((1200, 1200), 255, np.uint8)
    for entries in tiles.values():
        seen = sorted((e for e in entries if e[0] <= last), key=lambda e: e[0])
        img = tr = None
        for _, r in seen:
            if r.get("Clear:is_recursive") is not None:
                img = tr = None
            if r.get("SegmentationImage:buffer"):
                f = r["SegmentationImage:format"][0]
                img = np.frombuffer(bytes(r["SegmentationImage:buffer"][0]), np.uint8).reshape(f["height"], f["width"])
            if r.get("Transform3D:translation"):
                tr = r["Transform3D:translation"][0]
        if img is not None:
            x, y = int(round(tr[0])) + 400, int(round(tr[1])) + 400
            canvas[y : y + img.shape[0], x : x + img.shape[1]] = img
    x, y = [r["Arrows2D:origins"][0] for s, r in rows["/map/agent"] if s == last][0]
    assert canvas[int(y) + 400, int(x) + 400] == CLASSES.index("visited")


def test_the_true_map_panel_holds_the_scene_and_the_two_paths(tmp_path):
    """Read back: the true map is logged when its crop changes, the paths every step, and with the true pose
    the believed path is the true one."""
    rec = _record(tmp_path, "--max-steps", "30", "--mapper", "depth", "--pose", "gt", "--perception", "none")
    rows = _rows(rec / "episode-000.rrd")
    images = [r for _, r in rows["/true_map/image"]]
    assert 1 <= len(images) < 30

    def path(root):  # the path as the viewer shows it at the last step: the latest of each piece, joined
        pieces = sorted(p for p in rows if p.startswith(root + "/p"))
        out, logs = [], 0
        for p in pieces:
            strips = [r["LineStrips2D:strips"][0] for _, r in rows[p] if r.get("LineStrips2D:strips")]
            logs += len(strips)
            out += strips[-1][1:] if out else strips[-1]  # a piece starts at the previous one's last point
        return np.array(out), logs

    true, n_true = path("/true_map/true_path")
    believed, n_believed = path("/true_map/believed_path")
    assert true.shape == believed.shape and np.allclose(true, believed, atol=1e-4)  # the true pose: one path
    run = [json.loads(line) for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()][0]
    # one point per position the agent took (turns add none), joined into one line from the start
    assert 2 <= len(true) <= 31 and np.allclose(np.abs(np.diff(true, axis=0)).sum(1) > 0, True)
    length_m = np.linalg.norm(np.diff(true, axis=0), axis=1).sum() * 0.05
    assert length_m == pytest.approx(run["path_length"], rel=0.02, abs=0.05)
    assert n_true <= 30 and n_believed <= 30


def test_a_growing_path_is_logged_in_pieces_that_join_up():
    from viz.recorder import PATH_PIECE, RerunRecorder

    class Rec:  # stands in for the recording stream: keeps what was logged, in order
        def __init__(self):
            self.log_calls = []

        def log(self, path, value):
            self.log_calls.append((path, value))

    r = RerunRecorder()
    r.rec, r.path_pieces = Rec(), {}
    pts: list = []
    for i in range(3 * PATH_PIECE + 7):
        pts.append([float(i), float(i % 7)])
        r._log_path("map/trajectory", pts, lambda xy: list(map(list, xy)), frame=("crop", 0))

    def shown():  # the latest value of each piece, joined at the shared points
        latest = {}
        for path, v in r.rec.log_calls:
            if path.startswith("map/trajectory/p"):
                latest[path] = v
            elif path == "map/trajectory":  # a recursive clear
                latest = {}
        out = []
        for p in sorted(latest):
            out += latest[p][1:] if out else latest[p]
        return out

    assert shown() == pts
    logged = sum(len(v) for p, v in r.rec.log_calls)
    assert logged <= len(pts) * (PATH_PIECE + 1)  # linear in the path's length, not quadratic
    assert len({p for p, _ in r.rec.log_calls}) == 4  # pieces p000..p003
    n = len(r.rec.log_calls)
    r._log_path("map/trajectory", pts, lambda xy: list(map(list, xy)), frame=("crop", 40))  # the crop moved
    assert r.rec.log_calls[n][0] == "map/trajectory" and len(r.rec.log_calls) == n + 1 + 4  # cleared, all again
    assert shown() == pts


def test_the_switch_is_marked_once_and_the_mode_changes_are_state_changes(tmp_path):
    """The oracle's visibility passes T = 0.01 a few steps in (episode 0): the switch is marked at the step the
    run reports, the mode lanes go explore -> seek (-> stop), and the episode panel names the result."""
    flags = ["--max-steps", "60", "--mapper", "gt", "--pose", "gt", "--perception", "oracle", "--threshold", "0.01"]
    rec = _record(tmp_path, *flags)
    run = [json.loads(line) for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()][0]
    assert run["switch_step"] is not None
    rows = _rows(rec / "episode-000.rrd")
    marks = [s for s, r in rows["/plots/visibility/switch"] if s is not None]
    assert marks == [run["switch_step"]]  # the agent switches inside act() at step k; step k is logged after
    states = [(s, r["StateChange:state"][0]) for s, r in rows["/mode"] if r.get("StateChange:state")]
    assert states[0] == (0, "explore") and states[1] == (run["switch_step"], "seek")
    assert all(a[1] != b[1] for a, b in zip(states, states[1:]))  # logged on change only
    assert states[-1][1] == run["final_mode"]
    doc = [r["TextDocument:text"][0] for _, r in rows["/episode"]][-1]
    assert f"switch step: **{run['switch_step']}**" in doc
    assert ("**success**" if run["success"] else "**failure**") in doc


def test_a_sweep_records_each_threshold_beside_the_others(tmp_path):
    rec = tmp_path / "rec"
    argv = [sys.executable, "-m", "ans_debit.cli", "sweep", "--thresholds", "0.3,0.6", "--episodes", "1"]
    argv += ["--max-steps", "15", "--mapper", "depth", "--pose", "gt", "--out", str(tmp_path / "s"), "--rrd", str(rec)]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "T_0.30/" in (rec / "README.md").read_text()
    for t in (0.3, 0.6):
        rows = _rows(rec / f"T_{t:.2f}" / "episode-000.rrd")
        names = [r["RecordingInfo:name"][0] for _, r in rows["/__properties"] if r.get("RecordingInfo:name")]
        assert names[-1].startswith(f"T={t:g} ep 000 ")
        thr = [r["Scalars:scalars"][0] for s, r in rows["/plots/visibility/T"] if s is not None]
        assert len(thr) == 15 and set(thr) == {t}


def test_spawn_without_a_screen_is_a_one_line_error_and_writes_nothing(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    argv = [sys.executable, "-m", "ans_debit.cli", "run", "--episodes", "1", "--out", str(tmp_path / "r"), "--spawn"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "no screen" in p.stderr and "--rrd FOLDER" in p.stderr
    assert not (tmp_path / "r").exists()


def test_recording_sizes_add_up(two_episodes):
    from ans_debit.tools.bench import recording_sizes

    sizes = recording_sizes(two_episodes)
    assert sorted(sizes) == ["episode-000.rrd", "episode-001.rrd"]
    for name, s in sizes.items():
        assert s["steps"] == 45 and s["file_bytes"] == (two_episodes / name).stat().st_size
        assert s["decoded_bytes"] == sum(s["decoded_bytes_by_entity"].values())
        # the whole map (480 x 480 cells) is never logged at every step: the changed tiles are
        tiles = sum(v for k, v in s["decoded_bytes_by_entity"].items() if k.startswith("/map/tiles/"))
        assert 0 < tiles < 45 * 480 * 480 / 4


def test_only_viz_imports_rerun_at_runtime():
    code = (
        "import sys; import ans_debit.runs.runner, ans_debit.agent.navigator, ans_debit.sim.envs;"
        "import mapping.global_map, planning.fmm;"
        "print('rerun' in sys.modules)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.stdout.strip() == "False"


def _rejecting_run(tmp_path, *sets):
    """150 steps of the oracle on the true map and pose with T = 0.2 (its visibility passes T a few steps in)
    and the look before STOP demanding an impossible distance, so that every arrival is rejected, recorded:
    (the episode's record, the recording's rows)."""
    flags = ["--max-steps", "150", "--mapper", "gt", "--pose", "gt", "--perception", "oracle", "--threshold", "0.2"]
    sets = ("--set", "agent.switch.confirm_stop=true", "--set", "agent.switch.confirm_distance_m=0.001") + sets
    rec = _record(tmp_path, *flags, *sets, "--set", "agent.switch.confirm_ratio=1")
    run = [json.loads(line) for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()][0]
    return run, _rows(rec / "episode-000.rrd")


def test_the_evidence_rule_records_its_goal_belief_and_rejected_places(tmp_path):
    """The oracle's visibility passes T = 0.2 a few steps in: the belief layer appears (the goal-estimate
    colour's iso-lines), and with the look before STOP demanding an impossible
    distance every arrival is rejected and marked."""
    run, rows = _rejecting_run(tmp_path, "--set", "agent.switch.rule=evidence")
    lines = [r for s, r in rows.get("/map/belief", []) if r.get("LineStrips2D:strips") is not None]
    assert lines and run["switch_step"] is not None
    last = lines[-1]
    assert last["LineStrips2D:colors"] == [int.from_bytes(bytes([*PALETTE["goal_estimate"], 255]), "big")]
    strips = [np.asarray(x, float) for x in last["LineStrips2D:strips"]]
    assert all(len(x) >= 4 and (x[0] == x[-1]).all() for x in strips)  # closed outlines (a triangle has 4)
    # the highest level (three quarters of the peak) is drawn thickest (ui points are negative radii)
    assert min(last["LineStrips2D:radii"]) == pytest.approx(-(0.75 + 1.5 * 0.75))
    assert run["wrong_stop"] is False and run["rejected_places"] >= 1
    marks = [r for s, r in rows.get("/map/rejected", []) if r.get("Points2D:positions") is not None]
    assert marks and len(marks[-1]["Points2D:positions"]) == run["rejected_places"]
    assert marks[-1]["Points2D:colors"][0] == int.from_bytes(bytes([*PALETTE["rejected"], 255]), "big")
    events = [r["TextLog:text"][0] for s, r in rows.get("/log/episode", []) if r.get("TextLog:text") is not None]
    assert sum("place rejected at" in e for e in events) == run["rejected_places"]


def test_a_rejected_place_turns_light_brown_once_its_reject_for_steps_have_passed(tmp_path):
    """The ``first`` rule with ``reject_for_steps`` 15: every arrival is rejected (an impossible confirming
    distance); 15 steps after a rejection its mark turns from brown to light brown, relabelled, with an event."""
    run, rows = _rejecting_run(tmp_path, "--set", "agent.switch.reject_for_steps=15")
    assert run["rejected_places"] >= 1
    brown, light = (int.from_bytes(bytes([*PALETTE[k], 255]), "big") for k in ("rejected", "rejected_expired"))
    marks = [(step, r) for step, r in rows.get("/map/rejected", []) if r.get("Points2D:positions") is not None]
    events = [r["TextLog:text"][0] for s, r in rows.get("/log/episode", []) if r.get("TextLog:text") is not None]
    rejected = [int(e.split()[0]) for e in events if "place rejected at" in e and "hidden for" not in e]
    expired = [int(e.split()[0]) for e in events if "hidden for 15 steps: a sighting there switches again" in e]
    # hidden for the 15 acts from the one that rejected it: the rejection's event follows that act, the
    # expiry's precedes the 15th act after it
    assert rejected and expired[0] == rejected[0] + 14, events
    assert len(expired) <= len(rejected)  # once per place
    first = [r for step, r in marks if step is not None and step < expired[0]]
    after = [r for step, r in marks if step is not None and step >= expired[0]]
    assert first and first[-1]["Points2D:colors"] == [brown] and first[-1]["Points2D:labels"] == ["rejected"]
    assert after[0]["Points2D:colors"][0] == light
    assert after[0]["Points2D:labels"][0] == "rejected, may be looked at again"


def test_an_instance_imagenav_recording_shows_the_goal_object_and_the_object_estimate(tmp_path):
    """Instance-ImageNav: the goal object's true footprint is a closed dark-green outline on both maps and a
    box in the world, the goal camera keeps its own marker, and the estimate is labelled the object's."""
    from ans_debit.runs.episode_sets import stratified_order
    from ans_debit.sim.envs import shipped_episodes
    from ans_debit.sim.episodes import write_episodes

    ep = stratified_order(shipped_episodes("val", "instance_imagenav"))[13]  # the oracle sees it at once
    f = tmp_path / "one.json.gz"
    write_episodes([ep], f)
    flags = ["--task", "instance_imagenav", "--episodes-file", str(f), "--max-steps", "30"]
    rec = _record(tmp_path, *flags, "--mapper", "gt", "--pose", "gt", "--perception", "oracle")
    rows = _rows(rec / "episode-000.rrd")
    green = int.from_bytes(bytes([*PALETTE["goal_object"], 255]), "big")
    for root in ("/map", "/true_map"):
        lines = [r for s, r in rows.get(f"{root}/goal_object", []) if r.get("LineStrips2D:strips") is not None]
        assert lines, root
        strip = np.asarray(lines[-1]["LineStrips2D:strips"][0], float)
        assert len(strip) == 5 and (strip[0] == strip[-1]).all() and np.ptp(strip, axis=0).min() > 2
        assert lines[-1]["LineStrips2D:colors"] == [green]
    box = [r for s, r in rows["/world/goal_object"] if r.get("Boxes3D:half_sizes") is not None][0]
    assert box["Boxes3D:labels"] == [f"goal object (true): {ep.goal_object_category}"]
    assert [r for s, r in rows["/world/goal"] if r.get("Points3D:labels")][0]["Points3D:labels"] == [
        "goal camera (true)"
    ]
    est = [r for s, r in rows.get("/map/goal_estimate", []) if r.get("Points2D:labels") is not None]
    assert est and est[-1]["Points2D:labels"] == ["object estimate"]
