"""Scene resolution: a scene id or a path -> ``Scene``, with an in-process cache, and the data splits.

Scene specs
    ``procedural:v1/<seed>``   an embedded apartment (``procedural.generate``);
    ``procedural:v2/<seed>``   an interior of the richer generator v2 (``procedural_v2.generate``);
    ``procedural:v3/<seed>``   a plain interior of generator v3 (``procedural_v3.generate``);
    ``procedural:v4/<seed>``   a scanned floor plan of generator v4, extruded as a ROS map (``procedural_v4``);
    a file path                a mesh (.glb/.gltf/.obj/.ply) or a ROS map (.yaml), see ``meshio``.
Relative paths are tried as given, then under ``scenes_dir``.

Splits (procedural seeds; disjoint)
    train: 0 - 9,999 (and any seed >= 1,000,000)
    val:   the 14 seeds 10,000 - 10,013 (mirroring Gibson val's 14 scenes)
    test:  20,000 - 20,099 (never used for tuning; the shipped test episodes use the first 14)
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

from . import procedural, procedural_v2, procedural_v3, procedural_v4
from .meshio import SceneLoadError, load_scene_file
from .navgrid import NavGridConfig, navgrid_from_scene
from .scene import Scene

GENERATORS = {
    "v1": procedural.generate,
    "v2": procedural_v2.generate,
    "v3": procedural_v3.generate,
    "v4": procedural_v4.generate,
}
"""Procedural generator version (``procedural.VERSIONS``) -> ``generate(seed) -> Scene``."""
assert tuple(GENERATORS) == procedural.VERSIONS

VAL_SEEDS = tuple(range(10_000, 10_014))
TEST_SEEDS = tuple(range(20_000, 20_100))
TRAIN_SEED_RANGE = (0, 10_000)
SPLITS = ("train", "val", "test")


def split_of(seed: int) -> str:
    """The split a procedural seed belongs to ("train", "val", "test" or "unassigned")."""
    if seed in VAL_SEEDS:
        return "val"
    if seed in TEST_SEEDS:
        return "test"
    if TRAIN_SEED_RANGE[0] <= seed < TRAIN_SEED_RANGE[1] or seed >= 1_000_000:
        return "train"
    return "unassigned"


def split_scene_ids(split: str, version: str = "v1") -> list[str]:
    """Scene ids of a split of generator ``version`` (train: its first 10,000 seeds)."""
    if split == "val":
        seeds = VAL_SEEDS
    elif split == "test":
        seeds = TEST_SEEDS
    elif split == "train":
        seeds = range(*TRAIN_SEED_RANGE)
    else:
        raise ValueError(f"unknown split '{split}'; choose one of {', '.join(SPLITS)}")
    return [procedural.scene_id_for(s, version) for s in seeds]


def training_scenes(
    salt: int,
    seed: int,
    chunk: int,
    n: int,
    v2_share: float = 0.0,
    files: tuple[str, ...] = (),
    v3_share: float = 0.0,
    v4_share: float = 0.0,
):
    """The ``n`` scenes of a trainer's chunk ``chunk`` (each trainer its own ``salt``): distinct training
    apartments of generator v1, a ``v2_share`` of them of v2, a ``v3_share`` of v3 and a ``v4_share`` of v4
    (that draw is made only then, so a v1 run's scenes stay what they were, and a v1 + v2 run's too; the shares
    are stacked in that order on one uniform draw, so adding v4 leaves a v2 + v3 run's scenes as they were), or,
    given ``files``, the user's meshes."""
    import numpy as np

    if v2_share + v3_share + v4_share > 1.0 + 1e-9:
        raise ValueError(
            f"--v2-share {v2_share}, --v3-share {v3_share} and --v4-share {v4_share} add up to more than 1"
        )
    rng = np.random.default_rng(np.random.SeedSequence([salt, seed, chunk]))
    if files:
        return [files[int(k)] for k in rng.integers(0, len(files), n)]
    seeds = rng.choice(TRAIN_SEED_RANGE[1], n, replace=False)
    if v2_share > 0 or v3_share > 0 or v4_share > 0:
        r = rng.random(n)
        edges = np.cumsum([v2_share, v3_share, v4_share])
        versions = np.where(r < edges[0], "v2", np.where(r < edges[1], "v3", np.where(r < edges[2], "v4", "v1")))
    else:
        versions = ["v1"] * n
    return [f"procedural:{v}/{int(s)}" for v, s in zip(versions, seeds)]


def resolve_scene_path(spec: str, scenes_dir: str | Path | None = None) -> Path | None:
    """The file a non-procedural scene spec names (None for procedural ids); raises ``SceneLoadError``
    if it names neither (cheap: nothing is loaded)."""
    try:
        seed = procedural.parse_scene_id(spec)
    except ValueError as e:
        raise SceneLoadError(str(e)) from None
    if seed is not None:
        return None
    path = Path(spec)
    cands = [path] + ([Path(scenes_dir) / path, Path(scenes_dir) / path.name] if scenes_dir else [])
    found = next((c for c in cands if c.is_file()), None)
    if found is None:
        hint = f" (also looked under '{scenes_dir}')" if scenes_dir else " (pass --scenes-dir DIR where it lives)"
        raise SceneLoadError(
            f"scene '{spec}' is neither a procedural id like '{procedural.SCENE_PREFIX}123' nor an existing file{hint}"
        )
    return found


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 4


def keep_at_least(n: int) -> None:
    """Keep at least the last ``n`` scenes in memory (episodes in lockstep use several at once)."""
    global _CACHE_SIZE
    _CACHE_SIZE = max(_CACHE_SIZE, int(n))


def load_scene(
    spec: str,
    up: str = "y",
    scale: float = 1.0,
    scenes_dir: str | Path | None = None,
    start: tuple[float, float, float] | None = None,
) -> Scene:
    """The scene named by ``spec`` (cached: the last few scenes stay in memory). ``start`` (world x, y, z)
    picks the floor under it and the navigable component holding it (default: the largest). Raises
    ``SceneLoadError`` with a one-line message for anything unusable."""
    key = (spec, up, float(scale), str(scenes_dir) if scenes_dir else None, start)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    found = resolve_scene_path(spec, scenes_dir)
    if found is None:
        version, seed = procedural.parse_scene_ref(spec)
        scene = GENERATORS[version](seed)
    else:
        scene = load_scene_file(found, up=up, scale=scale, start=start)
        scene.scene_id = spec
    if start is not None:
        try:
            scene.attach_navgrid(navgrid_from_scene(scene, NavGridConfig(), start=(start[0], start[2])))
        except ValueError as e:
            raise SceneLoadError(str(e)) from None
    if found is not None:  # a file: make sure the agent can stand somewhere
        try:
            grid = scene.navgrid
        except ValueError as e:
            raise SceneLoadError(str(e)) from None
        if not grid.navigable.any():
            floor = float(grid.floor.sum()) * grid.spec.resolution_m**2
            raise SceneLoadError(
                f"scene '{spec}' has no navigable area ({floor:.1f} m^2 of floor at height {grid.floor_y:.2f}, none "
                f"with {grid.config.agent_radius_m} m of clearance); check --up and --scale"
            )
    _CACHE[key] = scene
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return scene
