"""Generator v2 and the training-time camera: v1 left exactly as it was (digests pinned from the code before
v2 existed), v2 deterministic, valid and varied, the camera's jitter and degradations, and the trainers' scene
draws."""

import math

import numpy as np
import pytest

from ans_debit.sim import procedural, procedural_v2
from ans_debit.sim.augment import degrade
from ans_debit.sim.scene import Room
from ans_debit.sim.scenes import load_scene, split_scene_ids

V1_DIGESTS = {0: "4e62154ebb912c98", 10000: "3a7bbb063dc28226", 20000: "b91734d0e3f115fe", 50000: "418b17c0f86a0592"}
"""``procedural.generate(seed).digest()`` at 7508d70, before generator v2."""


@pytest.mark.parametrize("seed", sorted(V1_DIGESTS))
def test_v1_scenes_are_what_they_were(seed):
    assert load_scene(f"procedural:v1/{seed}").digest() == V1_DIGESTS[seed]


def test_pool_keys_and_chunk_scenes_of_v1_runs_are_what_they_were():
    from ans_debit.training import pose as pose_training
    from ans_debit.training.mapper_data import chunk_scenes
    from ans_debit.training.pairs import PoolConfig

    assert PoolConfig().key() == "1167fb2e0a3d" and PoolConfig(goals=16).key() == "dc4150901f0b"  # (at 7508d70)
    assert PoolConfig(height_jitter_m=0.05).key() != PoolConfig().key()
    assert chunk_scenes(0, 3, 2) == ["procedural:v1/657", "procedural:v1/4207"]
    assert pose_training.chunk_scenes(0, 3, 2) == ["procedural:v1/9689", "procedural:v1/8338"]
    mixed = [s for c in range(40) for s in chunk_scenes(0, c, 2, v2_share=0.7)]
    share = np.mean([s.startswith("procedural:v2/") for s in mixed])
    assert 0.55 < share < 0.85 and all(s.startswith("procedural:v1/") for s in chunk_scenes(0, 3, 2, 0.0))
    assert chunk_scenes(0, 3, 4, files=("a.glb", "b.ply")) == chunk_scenes(0, 3, 4, files=("a.glb", "b.ply"))
    assert set(chunk_scenes(0, 3, 9, files=("a.glb", "b.ply"))) <= {"a.glb", "b.ply"}


def test_v2_ids_splits_and_errors():
    assert procedural.parse_scene_ref("procedural:v2/7") == ("v2", 7)
    assert procedural.parse_seed_range("procedural:v2/3-5") == ("v2", 3, 5) and procedural.parse_seed_range("x") is None
    assert split_scene_ids("val", "v2")[0] == "procedural:v2/10000"
    with pytest.raises(ValueError, match="unknown procedural generator version"):
        procedural.parse_scene_ref("procedural:v9/1")
    with pytest.raises(ValueError, match="not a procedural scene or range"):
        procedural.parse_seed_range("procedural:v2/9-3")


def test_v2_is_deterministic_valid_and_varied():
    styles, families = set(), set()
    for seed in (1, 8, 15, 25):
        s = load_scene(f"procedural:v2/{seed}")
        assert s.scene_id == f"procedural:v2/{seed}" and s.meta["generator"] == "v2"
        assert procedural_v2.build_apartment(seed, s.meta["attempt"]).digest() == s.digest()
        assert procedural.rooms_reachable(s, s.navgrid) and s.navgrid.navigable_area_m2 > 15
        assert 2.3 <= s.meta["wall_height_m"] <= 3.6
        styles.add(s.meta["style"])
        families |= {o.category for o in s.objects}
    assert len(styles) >= 3  # apartment, office, hall, open among these seeds
    assert {"window", "chair", "boxes"} <= families, families
    assert procedural_v2.build_apartment(1, 0).digest() != procedural_v2.build_apartment(2, 0).digest()


class _Boxes:
    """A mesh builder that only records its boxes."""

    def __init__(self):
        self.boxes = []

    def box(self, lo, hi, mat):
        self.boxes.append((lo, hi, mat))


def test_a_hall_too_narrow_for_partitions_still_builds():
    """v2 seed 8072 draws a hall under 3 m across: placing a partition 1.5 m off its walls raised
    (``high - low < 0``) and stopped a mapper training run at that chunk; now such a hall gets none, and a
    wide one still does."""
    s = load_scene("procedural:v2/8072")
    assert s.meta["style"] == "hall" and procedural.rooms_reachable(s, s.navgrid)
    mats = {"wall": "wall", "fabric": "fabric"}
    narrow = Room(0, "hall", (0, 0, 2.8, 6))
    for seed in range(5):
        assert procedural_v2._hall_structure(_Boxes(), np.random.default_rng(seed), narrow, mats, 2.5) == []
    wide = [_Boxes() for _ in range(5)]
    for seed, b in enumerate(wide):
        procedural_v2._hall_structure(b, np.random.default_rng(seed), Room(0, "hall", (0, 0, 8, 8)), mats, 2.5)
    assert sum(len(b.boxes) for b in wide) > 0


def test_open_plans_have_wide_openings_without_lintels():
    s = procedural_v2.build_apartment(15, 0)  # an open plan
    assert s.meta["style"] == "open" and s.meta["opened"]
    widths = [s.meta["doors"][k]["width"] for k in s.meta["opened"]]
    assert max(widths) > 1.2


def test_degrade_is_seeded_and_changes_the_image():
    rng = np.random.default_rng(0)
    img = (rng.random((112, 112, 3)) * 255).astype(np.uint8)
    assert degrade(img, np.random.default_rng(1), 0.0) is img
    a, b = degrade(img, np.random.default_rng(5), 1.0), degrade(img, np.random.default_rng(5), 1.0)
    assert a.dtype == np.uint8 and a.shape == img.shape and np.array_equal(a, b)
    assert np.abs(a.astype(int) - img).mean() > 2
    assert not np.array_equal(degrade(img, np.random.default_rng(6), 1.0), a)


def test_jittered_views_keep_their_own_camera_and_labels():
    from ans_debit.training.mapper_data import MapperDataConfig, ego_labels, frames_of_scene
    from ans_debit.training.pairs import PoolConfig, render_pool
    from mapping.projection import MapperConfig, project_depth

    scene = load_scene("procedural:v1/3")
    plain = render_pool(scene, PoolConfig(goals=2), 4)
    again = render_pool(scene, PoolConfig(goals=2), 4)
    assert np.array_equal(plain.T, again.T)
    jit = render_pool(scene, PoolConfig(goals=2, height_jitter_m=0.05, pitch_jitter_deg=3.0), 4)
    views = jit.part >= 0
    h = jit.T[views, 1, 3] - scene.floor_y
    pitch = np.degrees(np.arcsin(jit.T[views, 1, 2]))
    assert np.abs(h - 1.25).max() <= 0.05 + 1e-9 and np.abs(h - 1.25).max() > 0.005
    assert np.abs(pitch).max() <= 3.0 + 1e-6 and np.abs(pitch).max() > 0.3
    cam = PoolConfig().camera
    lab = ego_labels(scene, jit, cam, "depth")
    k = int(np.argmax(np.abs(h - 1.25)))
    i = np.nonzero(views)[0][k]  # the depth label of the most jittered view, projected with its own camera
    ref = project_depth(jit.depth[i], float(jit.hfov[i]), float(h[k]), MapperConfig(), math.radians(pitch[k]))
    assert np.array_equal(lab[i], np.stack(ref).astype(np.uint8))
    data = MapperDataConfig(goals=2, image_noise=1.0, height_jitter_m=0.05)
    train, held = (
        frames_of_scene("procedural:v1/3", data, 4),
        frames_of_scene("procedural:v1/3", data, 4, held_out=True),
    )
    assert not np.array_equal(train["rgb"], held["rgb"])
    assert np.array_equal(held["rgb"], render_pool(scene, PoolConfig(goals=2), 4).rgb)  # held-out frames stay clean
