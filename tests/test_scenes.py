import math

import numpy as np
import pytest

from ans_debit.sim import procedural
from ans_debit.sim.meshio import SceneLoadError, load_mesh, load_ros_map
from ans_debit.sim.render import Renderer
from ans_debit.sim.scenes import TEST_SEEDS, VAL_SEEDS, load_scene, split_of
from mapping.frames import Pose2D


def test_procedural_is_deterministic_and_seeds_differ(apartment):
    again = procedural.build_apartment(10000, apartment.meta["attempt"])
    assert again.digest() == apartment.digest()
    assert procedural.build_apartment(10001, 0).digest() != apartment.digest()


@pytest.mark.parametrize("seed", [0, 7, 123, 10005])
def test_procedural_apartment_properties(seed):
    s = load_scene(procedural.scene_id_for(seed))
    rooms = [r for r in s.rooms if r.kind != "corridor"]
    assert 3 <= len(rooms) <= 8
    area = sum(r.area_m2 for r in rooms)
    assert 40 <= area <= 150 * 1.05, area
    assert 2.5 <= s.meta["wall_height_m"] <= 3.0
    doors = s.meta["doors"]
    assert all(0.8 <= d["width"] <= 1.0 for d in doors) and len(doors) >= len(s.rooms) - 1
    assert procedural.rooms_reachable(s, s.navgrid)
    kinds = {o.category for o in s.objects}
    assert len(kinds) >= 4 and "picture" in kinds
    # no two rooms share their floor and wall materials
    floors = [m.name for m in s.materials if m.name.endswith("-floor")]
    assert len(floors) == len(s.rooms)
    walls = [m.texture for m in s.materials if m.name.endswith("-wall")]
    for i in range(len(walls)):
        for j in range(i + 1, len(walls)):
            assert not np.array_equal(walls[i], walls[j])


def test_scene_ids_and_splits():
    assert procedural.parse_scene_id("procedural:v1/42") == 42
    with pytest.raises(ValueError, match="unknown procedural generator version"):
        procedural.parse_scene_id("procedural:v9/42")
    with pytest.raises(SceneLoadError, match="non-negative integer"):
        load_scene("procedural:v1/abc")
    assert len(VAL_SEEDS) == 14 and not set(VAL_SEEDS) & set(TEST_SEEDS)
    assert split_of(5) == "train" and split_of(VAL_SEEDS[0]) == "val" and split_of(TEST_SEEDS[-1]) == "test"


def test_simple_room_glb_z_up():
    s = load_mesh("tests/data/simple_room.glb", up="z")
    assert math.isclose(s.floor_y, 0.15, abs_tol=0.01)  # the floor slab's top (file z = 0.15)
    g = s.navgrid
    # a ~10.5 x 10.9 m stage with a 2 x 2 m box and a table
    assert 85 < g.navigable_area_m2 < 112
    lo, hi = s.bounds
    assert math.isclose(hi[0] - lo[0], 10.53, abs_tol=0.05) and math.isclose(hi[2] - lo[2], 10.85, abs_tol=0.05)
    # the box (file x 1.37..3.37, y -2.39..-0.39 -> world z 0.39..2.39) and the table (file x,y -0.45..0.95)
    assert not g.is_navigable(2.37, 1.39)
    assert not g.is_navigable(0.25, -0.25)
    assert g.is_navigable(-3.0, 3.0)
    f = Renderer(s).render(Pose2D(-3.0, 3.0, 0.0))
    assert (f.depth > 0).any() and f.rgb.max() > 100
    # read Y-up by mistake: the "floor" is a wall now and the scene is implausible
    wrong = load_mesh("tests/data/simple_room.glb", up="y")
    assert wrong.navgrid.navigable_area_m2 < 0.5 * g.navigable_area_m2


def test_mesh_errors(tmp_path):
    with pytest.raises(SceneLoadError, match="does not exist"):
        load_mesh(tmp_path / "none.glb")
    (tmp_path / "x.stl").write_text("solid")
    with pytest.raises(SceneLoadError, match="suffix"):
        load_mesh(tmp_path / "x.stl")
    (tmp_path / "bad.glb").write_bytes(b"garbage")
    with pytest.raises(SceneLoadError, match="could not read"):
        load_mesh(tmp_path / "bad.glb")


def test_obj_with_vertex_colours(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=(4, 0.1, 4))
    box.apply_translation((0, -0.05, 0))
    box.visual.vertex_colors = np.tile([200, 40, 40, 255], (len(box.vertices), 1))
    path = tmp_path / "floor.ply"
    box.export(path)
    s = load_mesh(path)
    assert s.corner_color is not None and abs(s.floor_y) < 0.01
    f = Renderer(s).render(Pose2D(0.0, 1.0, 0.0), pitch_deg=-60)
    hit = f.depth > 0
    assert hit.any() and f.rgb[hit][:, 0].mean() > 2 * f.rgb[hit][:, 1].mean()  # red floor


def write_ros_map(tmp_path, negate=0):
    import cv2

    img = np.full((80, 100), 254, np.uint8)  # free
    img[:, :3] = img[:, -3:] = 0  # occupied borders
    img[:3, :] = img[-3:, :] = 0
    img[:50, 48:52] = 0  # an interior wall from the top
    img[0:10, 0:10] = 205  # unknown corner
    if negate:
        img = 255 - img
    cv2.imwrite(str(tmp_path / "map.pgm"), img)
    (tmp_path / "map.yaml").write_text(
        f"image: map.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\n"
        f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return tmp_path / "map.yaml"


def test_ros_map_floor_plan(tmp_path):
    s = load_ros_map(write_ros_map(tmp_path))
    g = s.navgrid
    # map 5 x 4 m at origin (-1, -2): ROS y up -> world z = -y; row 0 is the top (y = 2.0)
    x_mid = -1.0 + 50 * 0.05
    assert not g.is_navigable(x_mid, -(2.0 - 1.0))  # the interior wall near the top
    assert g.is_navigable(x_mid, -(-2.0 + 0.8))  # below the wall's end: free
    left, right = (x_mid - 1.0, -1.0), (x_mid + 1.0, -1.0)
    assert g.is_navigable(*left) and g.is_navigable(*right)
    d = g.geodesic_distance(*left, *right)
    assert d > 2.5  # around the wall, not through it
    neg = load_ros_map(write_ros_map(tmp_path / "n" if (tmp_path / "n").mkdir() is None else tmp_path, negate=1))
    assert abs(neg.navgrid.navigable_area_m2 - g.navigable_area_m2) < 1e-6


def test_ros_map_errors(tmp_path):
    (tmp_path / "m.yaml").write_text("resolution: 0.05\n")
    with pytest.raises(SceneLoadError, match="lacks image"):
        load_ros_map(tmp_path / "m.yaml")
    (tmp_path / "m.yaml").write_text("image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(SceneLoadError, match="named by .* does not exist"):
        load_ros_map(tmp_path / "m.yaml")


@pytest.mark.expensive
def test_many_seeds_generate_valid_apartments():
    for seed in range(200, 260):
        s = procedural.generate(seed)
        assert procedural.rooms_reachable(s, s.navgrid)
        assert 3 <= len([r for r in s.rooms if r.kind != "corridor"]) <= 8


def test_start_picks_the_component(tmp_path):
    from tests.conftest import box_room

    # an enclosed 1 x 1 m cell inside a room: its own component, smaller than the room
    room = box_room(
        width=6.0,
        depth=4.0,
        obstacles=[
            ((3.9, 0, 1.4), (5.5, 2.7, 1.5)),
            ((3.9, 0, 2.9), (5.5, 2.7, 3.0)),
            ((3.9, 0, 1.4), (4.0, 2.7, 3.0)),
            ((5.4, 0, 1.4), (5.5, 2.7, 3.0)),
        ],
    )
    import trimesh

    path = tmp_path / "room.ply"
    trimesh.Trimesh(room.vertices, room.triangles, process=False).export(path)
    big = load_scene(str(path))
    assert big.navgrid.is_navigable(1.0, 1.0) and not big.navgrid.is_navigable(4.7, 2.2)
    small = load_scene(str(path), start=(4.7, 0.0, 2.2))
    assert small.navgrid.is_navigable(4.7, 2.2) and not small.navgrid.is_navigable(1.0, 1.0)
    with pytest.raises(SceneLoadError, match="not navigable"):
        load_scene(str(path), start=(3.95, 0.0, 2.2))


def _read_pgm(path) -> np.ndarray:
    """A binary PGM (P5, 8 bits) read by hand: the magic, width, height and maximum (comments skipped), then
    the rows."""
    raw = path.read_bytes()
    tokens, i = [], 0
    while len(tokens) < 4:
        while raw[i : i + 1].isspace():
            i += 1
        if raw[i : i + 1] == b"#":
            while raw[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while not raw[j : j + 1].isspace():
            j += 1
        tokens.append(raw[i:j])
        i = j
    assert tokens[0] == b"P5" and int(tokens[3]) == 255
    w, h = int(tokens[1]), int(tokens[2])
    return np.frombuffer(raw[i + 1 : i + 1 + w * h], np.uint8).reshape(h, w)


def test_a_real_buildings_floor_plan_becomes_the_scene_its_pixels_describe(tmp_path):
    """The Willow Garage office's floor plan (tests/data/willow.yaml, a ROS map_server map; PROVENANCE.md),
    a 24 x 20 m part of it cut out here so that the test is quick: every occupied pixel is an obstacle of the
    scene's grid, nearly every free pixel clear of the walls by more than the agent's radius is navigable, and the
    navigable area is no more than the free pixels' (ROS: row 0 is the top of the map, y up -> world z = -y)."""
    from pathlib import Path

    import cv2

    data = Path(__file__).parent / "data"
    assert "resolution: 0.1" in (data / "willow.yaml").read_text()
    full = _read_pgm(data / "willow-full.pgm")
    assert full.shape == (587, 540)
    part = full[150:350, 100:340]  # offices and corridors of the building's north part
    cv2.imwrite(str(tmp_path / "part.pgm"), part)
    (tmp_path / "part.yaml").write_text("image: part.pgm\nresolution: 0.1\norigin: [3.0, -1.0, 0.0]\n")
    g = load_ros_map(tmp_path / "part.yaml").navgrid
    occupancy = (255 - part.astype(float)) / 255
    occupied, free = occupancy > 0.65, occupancy < 0.196
    assert occupied.sum() > 1000 and free.sum() > 20000
    H = part.shape[0]

    def world(r, c):
        return 3.0 + (c + 0.5) * 0.1, -(-1.0 + (H - r - 0.5) * 0.1)

    rng = np.random.default_rng(0)
    cells = np.argwhere(occupied)
    assert not any(g.is_navigable(*world(r, c)) for r, c in cells[rng.choice(len(cells), 400, replace=False)])
    # the free pixels 0.2 m from anything else, in the largest piece they form (the grid keeps one piece)
    n, labels = cv2.connectedComponents(
        (cv2.erode(free.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0).astype(np.uint8)
    )
    largest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    clear = np.argwhere(labels == largest)
    ok = [g.is_navigable(*world(r, c)) for r, c in clear[rng.choice(len(clear), 400, replace=False)]]
    assert np.mean(ok) > 0.97, np.mean(ok)
    assert 0.5 * free.sum() * 0.01 < g.navigable_area_m2 <= free.sum() * 0.01
