"""Generator v3 (plain interiors): v1 and v2 left as they were (digests and the trainers' v1 + v2 draws pinned
from the code before v3 existed), each look what it says (a bare floor plan with flat light, one set of
surfaces for the building, flat colours), deterministic and valid, and a pool of pairs on a bare scene."""

from functools import lru_cache

import numpy as np
import pytest

from ans_debit.sim import procedural, procedural_v3
from ans_debit.sim.scenes import GENERATORS, load_scene, training_scenes

V2_DIGESTS = {0: "bd251616386f13a2", 10000: "bd84a2b5e2e03f5f", 60000: "f12dfd7c26be4e3f"}
"""``procedural_v2.generate(seed).digest()`` at 327af99, before generator v3."""


@pytest.mark.parametrize("seed", sorted(V2_DIGESTS))
def test_v2_scenes_are_what_they_were(seed):
    assert load_scene(f"procedural:v2/{seed}").digest() == V2_DIGESTS[seed]


def test_v1_and_v2_draws_of_the_trainers_are_what_they_were():
    from ans_debit.training.encoder import chunk_scenes

    # at 327af99, before v3: the encoder's chunk 3 of seed 0 with half of its scenes from v2
    before = ["procedural:v1/2708", "procedural:v1/3462", "procedural:v2/9531", "procedural:v1/879"]
    assert chunk_scenes(0, 3, 4, 0.5) == before
    assert chunk_scenes(0, 3, 4, 0.5, 0.0) == chunk_scenes(0, 3, 4, 0.5)
    drawn = [s for c in range(60) for s in training_scenes(0x7C0, 1, c, 4, 0.25, v3_share=0.4)]
    shares = {v: np.mean([s.startswith(f"procedural:{v}/") for s in drawn]) for v in ("v1", "v2", "v3")}
    assert abs(shares["v1"] - 0.35) < 0.1 and abs(shares["v2"] - 0.25) < 0.1 and abs(shares["v3"] - 0.4) < 0.1
    with pytest.raises(ValueError, match="add up to more than 1"):
        training_scenes(0x7C0, 1, 0, 4, 0.7, v3_share=0.4)


def test_the_mapper_and_pose_trainers_draw_v3_too():
    from ans_debit.training import pose
    from ans_debit.training.mapper_data import MapperDataConfig, chunk_scenes

    for draw in (lambda c: chunk_scenes(0, c, 4, 0.2, (), 0.5), lambda c: pose.chunk_scenes(0, c, 4, 0.2, 0.5)):
        drawn = [s for c in range(30) for s in draw(c)]
        assert 0.3 < np.mean([s.startswith("procedural:v3/") for s in drawn]) < 0.7
    assert chunk_scenes(0, 3, 2, 0.0, (), 0.0) == ["procedural:v1/657", "procedural:v1/4207"]  # v1 runs as before
    with pytest.raises(ValueError, match="--v3-share 0.9 is outside"):
        MapperDataConfig(v2_share=0.2, v3_share=0.9).check()
    with pytest.raises(ValueError, match="--v3-share 0.9 is outside"):
        pose.PoseDataConfig(v2_share=0.2, v3_share=0.9).check()


def test_v3_ids_and_generators():
    assert procedural.parse_scene_ref("procedural:v3/12") == ("v3", 12)
    assert GENERATORS["v3"] is procedural_v3.generate
    assert procedural.parse_seed_range("procedural:v3/5-7") == ("v3", 5, 7)


def _wall_materials(scene) -> set[int]:
    """Material ids of the triangles that face sideways and reach above 2.2 m: the rooms' walls."""
    tris = scene.vertices[scene.triangles]
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    sideways = np.abs(n[:, 1]) < 1e-6 * np.linalg.norm(n, axis=1).clip(1e-12) + 1e-9
    high = tris[:, :, 1].max(1) > 2.2
    return set(np.unique(scene.tri_material[sideways & high]).tolist())


@lru_cache(maxsize=2)
def _by_look(n: int = 16) -> dict[str, list]:
    out: dict[str, list] = {}
    for seed in range(n):
        scene = load_scene(f"procedural:v3/{seed}")
        out.setdefault(scene.meta["look"], []).append(scene)
    return out


def test_every_look_is_drawn_and_is_what_it_says():
    looks = _by_look()
    assert set(looks) == set(procedural_v3.LOOKS)
    for scene in looks["floorplan"]:
        assert scene.objects == [] and (scene.tri_light == -1).all() and len(scene.lighting.positions) == 0
        assert len(_wall_materials(scene)) <= 2, "a floor plan's walls share one surface (and the door frames')"
    for scene in looks["uniform"]:
        assert scene.objects and len(scene.rooms) > 1
        names = {scene.materials[m].name for m in _wall_materials(scene)}
        assert len([n for n in names if n.endswith("-wall")]) == 1, names
    for scene in looks["untextured"]:
        assert scene.objects
        for m in scene.materials:
            t = m.texture.reshape(-1, 3).astype(np.float32)
            assert t.std(0).max() < 6.0, f"{m.name} is not flat"
    # v2 itself keeps a surface per room
    v2 = load_scene("procedural:v2/0")
    assert len([m.name for m in v2.materials if m.name.endswith("-wall")]) == len(v2.rooms)


def test_v3_is_deterministic_valid_and_not_v2():
    for seed in (3, 8):
        s = load_scene(f"procedural:v3/{seed}")
        assert procedural_v3.build_apartment(seed, s.meta["attempt"]).digest() == s.digest()
        assert s.scene_id == f"procedural:v3/{seed}" and s.meta["generator"] == "v3"
        assert s.navgrid.navigable.sum() * s.navgrid.spec.resolution_m**2 > 8.0
        assert s.digest() != load_scene(f"procedural:v2/{seed}").digest()


def test_a_pool_of_mixed_goal_views_on_a_bare_floor_plan_uses_the_agents_goal_views():
    from ans_debit.training.pairs import PoolConfig, render_pool

    bare = next(s for s in _by_look()["floorplan"])
    pool = render_pool(bare, PoolConfig(goals=2, goal_camera="mixed"), 3)
    assert len({int(g) for g in pool.goal[pool.part >= 0]}) == 2
    with pytest.raises(Exception, match="no furniture"):
        render_pool(bare, PoolConfig(goals=2, goal_camera="object"), 3)
