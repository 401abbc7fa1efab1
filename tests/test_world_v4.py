"""Generator v4 (scanned floor plans extruded as ROS maps): v1-v3 and the ROS loader left as they were (digests
and the trainers' draws pinned from the code before v4 existed), the simulated scan against hand-made grids,
the extruded scene in its layout's frame, deterministic and valid, and the trainers' v4 draws."""

import numpy as np
import pytest

from ans_debit.sim import procedural, procedural_v4
from ans_debit.sim.meshio import load_ros_map
from ans_debit.sim.scenes import GENERATORS, load_scene, training_scenes

V3_DIGESTS = {0: "a091a75de80dfbf5", 60000: "1b4ef27ee1f9a8dc"}
"""``procedural_v3.generate(seed).digest()`` at f9b8095, before generator v4."""
CROP_DIGEST = "98eb10d733238e08"
"""``load_ros_map`` of the Willow plan's crop below, at f9b8095, before its extrusion became a function (the whole
plan's digest, ccb87140dfd4a0b7, was checked the same way; it takes half a minute to build)."""

NO_NOISE = {"miss": 0.0, "speckle_per_m2": 0.0, "unseen_blobs": 0, "thicken": False}


@pytest.mark.parametrize("seed", sorted(V3_DIGESTS))
def test_v3_scenes_are_what_they_were(seed):
    assert load_scene(f"procedural:v3/{seed}").digest() == V3_DIGESTS[seed]


def test_the_ros_map_loader_extrudes_as_before(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "crop.pgm"), cv2.imread("tests/data/willow-full.pgm", 0)[200:330, 180:320])
    (tmp_path / "crop.yaml").write_text(
        "image: crop.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    assert load_ros_map(tmp_path / "crop.yaml").digest() == CROP_DIGEST


def test_draws_without_v4_are_what_they_were():
    from ans_debit.training import pose
    from ans_debit.training.encoder import chunk_scenes
    from ans_debit.training.mapper_data import chunk_scenes as mapper_chunk_scenes

    # at f9b8095, before v4 (test_world_v3 pins the same two from before v3)
    assert chunk_scenes(0, 3, 4, 0.5, 0.0, 0.0) == [
        "procedural:v1/2708",
        "procedural:v1/3462",
        "procedural:v2/9531",
        "procedural:v1/879",
    ]
    assert mapper_chunk_scenes(0, 3, 2, 0.0, (), 0.0, 0.0) == ["procedural:v1/657", "procedural:v1/4207"]
    for c in range(20):  # a v2 + v3 run's scenes stay where they were; v4 takes only some of its v1 draws
        before = training_scenes(0x3A9, 5, c, 6, 0.25, (), 0.4)
        after = training_scenes(0x3A9, 5, c, 6, 0.25, (), 0.4, 0.2)
        for a, b in zip(before, after):
            assert a == b or (a.startswith("procedural:v1/") and b == a.replace("v1/", "v4/"))
    assert pose.chunk_scenes(0, 3, 2, 0.0, 0.0, 0.0) == pose.chunk_scenes(0, 3, 2)


def test_the_trainers_draw_v4_in_its_share_and_refuse_shares_over_one():
    from ans_debit.training import pose
    from ans_debit.training.mapper_data import MapperDataConfig, chunk_scenes

    drawn = [s for c in range(60) for s in training_scenes(0x7C0, 1, c, 4, 0.2, (), 0.3, 0.3)]
    shares = {v: np.mean([s.startswith(f"procedural:{v}/") for s in drawn]) for v in ("v1", "v2", "v3", "v4")}
    for v, want in (("v1", 0.2), ("v2", 0.2), ("v3", 0.3), ("v4", 0.3)):
        assert abs(shares[v] - want) < 0.1, shares
    for draw in (lambda c: chunk_scenes(0, c, 4, 0.0, (), 0.0, 0.5), lambda c: pose.chunk_scenes(0, c, 4, 0, 0, 0.5)):
        assert 0.3 < np.mean([s.startswith("procedural:v4/") for c in range(30) for s in draw(c)]) < 0.7
    with pytest.raises(ValueError, match="add up to more than 1"):
        training_scenes(0x7C0, 1, 0, 4, 0.5, (), 0.3, 0.3)
    with pytest.raises(ValueError, match="--v4-share 0.5 is outside"):
        MapperDataConfig(v2_share=0.3, v3_share=0.3, v4_share=0.5).check()
    with pytest.raises(ValueError, match="--v4-share 0.5 is outside"):
        pose.PoseDataConfig(v2_share=0.3, v3_share=0.3, v4_share=0.5).check()
    MapperDataConfig(v2_share=0.2, v3_share=0.3, v4_share=0.5).check()


def test_v4_ids_and_generators():
    assert procedural.parse_scene_ref("procedural:v4/12") == ("v4", 12)
    assert GENERATORS["v4"] is procedural_v4.generate


def _room(wall: int) -> tuple[np.ndarray, np.ndarray]:
    """A 20 x 30 cell room inside walls ``wall`` cells thick, on a grid with 2 cells of margin: (floor, obstacle)."""
    H, W = 20 + 2 * wall + 4, 30 + 2 * wall + 4
    obstacle = np.zeros((H, W), bool)
    obstacle[2 : H - 2, 2 : W - 2] = True
    obstacle[2 + wall : H - 2 - wall, 2 + wall : W - 2 - wall] = False
    floor = np.zeros((H, W), bool)
    floor[2 + wall : H - 2 - wall, 2 + wall : W - 2 - wall] = True
    return floor, obstacle


def test_a_clean_scan_marks_the_walls_inner_face_only():
    floor, obstacle = _room(wall=3)  # free rows 5-24, cols 5-34; walls rows 2-4 / 25-27, cols 2-4 / 35-37
    occ, known = procedural_v4.scan_map(np.random.default_rng(0), floor, obstacle, 0.05, 1, NO_NOISE)
    face = np.zeros_like(occ)
    face[4, 5:35] = face[25, 5:35] = face[5:25, 4] = face[5:25, 35] = True  # no corner touches the floor
    assert (occ == face).all(), "only the face the scans see is occupied"
    assert (known == (face | floor)).all(), "the inside of a thick wall and the outside are unknown"
    thick, _ = procedural_v4.scan_map(np.random.default_rng(0), floor, obstacle, 0.05, 1, {**NO_NOISE, "thicken": True})
    assert (thick >= occ).all() and thick[3, 5:35].all() and thick[4, 4] and not thick[2].any()


def test_missed_hits_read_free_and_speckle_lands_on_free_floor():
    floor, obstacle = _room(wall=2)
    rng = np.random.default_rng(1)
    occ, known = procedural_v4.scan_map(rng, floor, obstacle, 0.05, 1, {**NO_NOISE, "miss": 1.0})
    assert not occ.any() and known[floor].all() and known.sum() > floor.sum()
    big_floor = np.ones((400, 400), bool)
    occ, known = procedural_v4.scan_map(
        np.random.default_rng(2), big_floor, np.zeros_like(big_floor), 0.05, 1, {**NO_NOISE, "speckle_per_m2": 0.4}
    )
    area = big_floor.sum() * 0.05**2  # 400 m^2: 160 points expected
    assert 110 < occ.sum() < 210 and known.all()
    occ, known = procedural_v4.scan_map(
        np.random.default_rng(3), big_floor, np.zeros_like(big_floor), 0.05, 1, {**NO_NOISE, "unseen_blobs": 3}
    )
    unseen = (~known).sum() * 0.05**2
    assert not occ.any() and 3 * np.pi * 0.3**2 * 0.8 < unseen < 3 * np.pi * 1.2**2 * 1.05 and area > unseen


def test_pooling_halves_the_grid_and_keeps_thin_walls():
    floor, obstacle = _room(wall=1)
    occ, known = procedural_v4.scan_map(np.random.default_rng(0), floor, obstacle, 0.05, 2, NO_NOISE)
    assert occ.shape == (-(-floor.shape[0] // 2), -(-floor.shape[1] // 2))
    assert occ[2:11, 1].all() and occ[1, 2:16].all() and occ[2:11, 16].all(), "a one-cell wall survives pooling"


@pytest.fixture(scope="module")
def v4_scene():
    return load_scene("procedural:v4/50003")


def test_a_v4_scene_is_its_layouts_scan_in_the_layouts_frame(v4_scene):
    s = v4_scene
    assert s.scene_id == "procedural:v4/50003" and s.meta["generator"] == "v4" and s.objects == []
    assert procedural_v4.build_apartment(50003, s.meta["attempt"]).digest() == s.digest()
    layout = load_scene(s.meta["layout"])
    assert s.rooms == layout.rooms
    g, lg = s.navgrid, layout.navgrid
    assert g.navigable.sum() * g.spec.resolution_m**2 > 8.0
    # the extruded walls stand where the layout's obstacles are: most obstacle cells of the v4 scene lie within
    # a map pixel of one of the layout's (a flipped or shifted frame puts them elsewhere)
    r, c = np.nonzero(g.obstacle)
    x, z = g.spec.cell_to_world(r, c)
    lr, lc = lg.spec.world_to_cell(x, z)
    ok = lg.spec.in_bounds(lr, lc)
    import cv2

    near = cv2.dilate(lg.obstacle.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert ok.mean() > 0.99 and near[lr[ok], lc[ok]].mean() > 0.9
    # and it is navigable where the layout is: the v4 scene's navigable cells are mostly the layout's free floor
    r, c = np.nonzero(g.navigable)
    lr, lc = lg.spec.world_to_cell(*g.spec.cell_to_world(r, c))
    ok = lg.spec.in_bounds(lr, lc)
    assert (lg.floor & ~lg.obstacle)[lr[ok], lc[ok]].mean() > 0.95
