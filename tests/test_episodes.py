import gzip
import json
import math

import numpy as np
import pytest

from ans_debit.sim.envs import shipped_episodes
from ans_debit.sim.episodes import (
    DIFFICULTY_BINS,
    EpisodeFileError,
    EpisodeGenConfig,
    episodes_info,
    generate_episodes,
    generate_instance_episodes,
    read_episodes,
    write_episodes,
)
from ans_debit.sim.meshio import SceneLoadError
from ans_debit.sim.render import Renderer
from ans_debit.sim.scenes import VAL_SEEDS, load_scene

REAL = "tests/data/pointnav_gibson_v1_val_mini.json.gz"


def test_generated_episodes_respect_bins_and_are_seeded(apartment):
    r = Renderer(apartment)
    eps = generate_episodes(apartment, 12, seed=3, renderer=r)
    again = generate_episodes(apartment, 12, seed=3, renderer=r)
    assert [e.to_habitat() for e in eps] == [e.to_habitat() for e in again]
    assert [e.to_habitat() for e in eps] != [
        e.to_habitat() for e in generate_episodes(apartment, 12, seed=4, renderer=r)
    ]
    g = apartment.navgrid
    for e in eps:
        lo, hi = DIFFICULTY_BINS[e.difficulty]
        s, t = e.start_pose, e.goal_pose
        assert lo <= e.geodesic_distance < hi
        assert g.is_navigable(s.x, s.z) and g.is_navigable(t.x, t.z)
        assert math.isclose(g.geodesic_distance(s.x, s.z, t.x, t.z), e.geodesic_distance, rel_tol=1e-6)
        assert e.geodesic_distance >= e.euclidean_distance - 1e-6
    assert {e.difficulty for e in eps} == {"easy", "medium", "hard"}
    ratios = [e.geodesic_distance / e.euclidean_distance for e in eps]
    assert sum(x >= 1.1 for x in ratios) >= 3


def test_habitat_round_trip(tmp_path, apartment):
    eps = generate_episodes(apartment, 6, seed=0)
    for name in ("eps.json.gz", "eps.json"):
        write_episodes(eps, tmp_path / name)
        back = read_episodes(tmp_path / name)
        assert [e.to_habitat() for e in back] == [e.to_habitat() for e in eps]
    raw = json.loads(gzip.decompress((tmp_path / "eps.json.gz").read_bytes()))
    e0 = raw["episodes"][0]
    assert set(e0) >= {"episode_id", "scene_id", "start_position", "start_rotation", "goals", "info"}
    assert len(e0["start_rotation"]) == 4 and e0["goals"][0]["radius"] == 1.0


def test_bare_list_form_with_int_ids(tmp_path, apartment):
    eps = generate_episodes(apartment, 3, seed=1)
    items = [e.to_habitat() for e in eps]
    for i, d in enumerate(items):
        d["episode_id"] = i
        d["info"] = {"geodesic_distance": d["info"]["geodesic_distance"], "difficulty": "easy"}
        del d["goals"][0]["rotation"]
    (tmp_path / "bare.json").write_text(json.dumps(items))
    back = read_episodes(tmp_path / "bare.json")
    assert [e.episode_id for e in back] == ["0", "1", "2"]
    assert all(e.difficulty == "easy" for e in back)
    # missing goal rotation: a yaw from the id's CRC32, stable across reads
    assert [e.goal_rotation for e in back] == [e.goal_rotation for e in read_episodes(tmp_path / "bare.json")]


def test_real_habitat_file_reads_and_unknown_scene_fails_clearly():
    eps = read_episodes(REAL)
    assert len(eps) == 30 and all(isinstance(e.episode_id, str) for e in eps)
    info = episodes_info(eps)
    assert info["num_scenes"] == 3 and info["count"] == 30
    with pytest.raises(SceneLoadError, match="neither a procedural id"):
        load_scene(eps[0].scene_id)


def test_bad_files(tmp_path):
    with pytest.raises(EpisodeFileError, match="does not exist"):
        read_episodes(tmp_path / "nope.json.gz")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(EpisodeFileError, match="not \\(gzipped\\) JSON"):
        read_episodes(tmp_path / "bad.json")
    (tmp_path / "obj.json").write_text('{"foo": 1}')
    with pytest.raises(EpisodeFileError, match="without an 'episodes' list"):
        read_episodes(tmp_path / "obj.json")
    (tmp_path / "ep.json").write_text('{"episodes": [{"episode_id": 1}]}')
    with pytest.raises(EpisodeFileError, match="malformed episode"):
        read_episodes(tmp_path / "ep.json")


def test_shipped_val_set():
    eps = shipped_episodes("val")
    info = episodes_info(eps)
    assert info["count"] == 14 * 30 and info["num_scenes"] == 14
    assert info["difficulty"] == {"easy": 140, "hard": 140, "medium": 140}
    assert {e.scene_id for e in eps} == {f"procedural:v1/{s}" for s in VAL_SEEDS}
    test_scenes = {e.scene_id for e in shipped_episodes("test")}
    assert not test_scenes & {e.scene_id for e in eps}
    iin = shipped_episodes("val", "instance_imagenav")
    assert all(e.is_instance and 40 <= e.goal_camera["hfov_deg"] <= 90 for e in iin)


def test_instance_episodes(apartment):
    eps = generate_instance_episodes(apartment, 6, seed=0, renderer=Renderer(apartment))
    for e in eps:
        obj = apartment.objects[e.goal_object_id]
        assert obj.category == e.goal_object_category
        assert 0.8 <= e.goal_camera["height_m"] <= 1.6
        lo, hi = DIFFICULTY_BINS[e.difficulty]
        assert lo <= e.geodesic_distance < hi


def test_impossible_bin_fails_with_a_clear_message():
    from tests.conftest import box_room

    small = box_room(width=3.0, depth=3.0)
    with pytest.raises(ValueError, match="no start/goal pair"):
        generate_episodes(small, 1, 0, EpisodeGenConfig(bins=("hard",), max_tries_per_episode=20))
    assert np.isfinite(small.navgrid.navigable_area_m2)


def test_shipped_set_is_reproduced_by_its_committed_command(tmp_path):
    from ans_debit.cli import main

    out = tmp_path / "val2.json.gz"
    assert (
        main(
            [
                "episodes",
                "make-split",
                "--split",
                "val",
                "--scenes",
                "2",
                "--per-bin",
                "10",
                "--seed",
                "0",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    made = [e.to_habitat() for e in read_episodes(out)]
    shipped = [e.to_habitat() for e in shipped_episodes("val")][: len(made)]
    assert made == shipped


def test_a_set_of_scenes_outside_the_splits_is_each_scene_generated_with_seed_plus_k(tmp_path):
    """make-split --scene-ids A-B: scene k's episodes are those of generate on that scene with seed + k."""
    from ans_debit.cli import main
    from ans_debit.sim.episodes import EpisodeGenConfig, generate_episodes
    from ans_debit.sim.render import Renderer
    from ans_debit.sim.scenes import load_scene

    out = tmp_path / "other.json.gz"
    args = ["episodes", "make-split", "--scene-ids", "procedural:v1/50001-50002", "--per-bin", "1", "--seed", "7"]
    assert main([*args, "--bins", "easy,medium", "--out", str(out)]) == 0
    made = read_episodes(out)
    assert [e.scene_id for e in made] == ["procedural:v1/50001"] * 2 + ["procedural:v1/50002"] * 2
    assert all(e.episode_id.startswith(f"other-{e.scene_id.rsplit('/', 1)[1]}-") for e in made)
    for k, sid in enumerate(("procedural:v1/50001", "procedural:v1/50002")):
        scene = load_scene(sid)
        want = generate_episodes(scene, 2, 7 + k, EpisodeGenConfig(bins=("easy", "medium")), renderer=Renderer(scene))
        got = made[2 * k : 2 * k + 2]
        assert [(e.start_pose, e.goal_pose) for e in got] == [(e.start_pose, e.goal_pose) for e in want]
