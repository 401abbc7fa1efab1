"""Training and evaluation pairs for the goal detector, rendered by the embedded simulator.

RPEV pairs (as DEBiT samples them). In a scene: a goal view at a navigable point (a goal yaw that does
not face a wall, as the episode generator draws it); a start point 4.5-10 m away by geodesic distance; the
shortest path between them, cut into five parts by geodesic distance to the goal (``PARTS``: up to 1 m
"in reach", 1-1.5, 1.5-2, 2-4, beyond 4 m "far"); ``views_per_part`` positions on each part, each with
an orientation that looks towards the goal (within +-45 deg) with probability ``toward_goal_prob`` and is
uniform otherwise. Each (view, goal view) pair is labelled from the renders' depth, with no re-rendering:
the goal camera's pose in the view's camera (t, R; ``sim.labels.relative_pose``) and the visibility v*
(``sim.labels.visibility``).

View pools. The views of one scene (for one pool config and seed) are rendered once into a cache
(``~/.cache/ans-debit/pools``, or ``ANS_DEBIT_CACHE``), named by a hash of the pool config, the scene's
content digest and the seed, so a changed config never reuses stale renders; pairs are formed from the
stored views, and further pairs of any two views of a pool can be labelled combinatorially
(``ViewPool.label``). Pools are rendered in worker processes (``build_pools(..., workers=N)``).

Instance-ImageNav goal cameras (``goal_camera="instance"``): the goal view gets a field of view of 40-90
deg, a height of 0.8-1.6 m and a pitch of -20..+10 deg, rendered at the agent's image size, at a navigable
point looking anywhere. ``goal_camera="object"``: the goal view is an Instance-ImageNav goal as the episodes
draw it (``sim.episodes.object_camera``): a piece of furniture seen from 1.0-2.5 m, aimed at its centre
(yaw and pitch), at least 5% of the view on the object. ``goal_camera="mixed"``: each goal view is the
agent's or an ``object`` one with equal odds (one set of pairs for both tasks); in a scene without such furniture
(generator v3's bare floor plans) every goal view is the agent's.

A pair set (``ans-debit pairs make``) is a folder: ``pairs.npz`` (views and pair indices with labels),
``pairs.json`` (config, scenes, counts, a content hash) and ``pairs.png`` (histograms of v* and of the
geodesic distance per part).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mapping.frames import Pose2D, camera_to_world

from ..sim.camera import CameraConfig

PARTS = ((0.0, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 4.0), (4.0, math.inf))
PART_NAMES = ("<=1m", "1-1.5m", "1.5-2m", "2-4m", ">4m")
POOL_VERSION = 1


class PoolError(ValueError):
    """A scene or request that gives no pairs (the message says why)."""


GOAL_CAMERAS = ("agent", "instance", "object", "mixed")
"""What a pool's goal views are (``PoolConfig.goal_camera``; the module docstring)."""


@dataclass(frozen=True)
class PoolConfig:
    """How the views of a scene are drawn (module docstring)."""

    goals: int = 8
    """Goal views per scene (each with its path and views)."""
    views_per_part: int = 2
    """Views on each of the five parts of a path."""
    min_path_m: float = 4.5
    """Start-to-goal geodesic distance: at least this (so the path reaches the far part)..."""
    max_path_m: float = 10.0
    """...and at most this (metres)."""
    toward_goal_prob: float = 0.5
    """Probability that a view looks towards the goal (within +-45 deg) rather than anywhere."""
    goal_camera: str = "agent"
    """agent (the agent's camera), instance (Instance-ImageNav goal cameras at any navigable point), object
    (Instance-ImageNav goals: aimed at a piece of furniture) or mixed (agent or object, equal odds)."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The agent's camera."""
    height_jitter_m: float = 0.0
    """Views along the paths are taken with the camera up to this much higher or lower (a robot's range)..."""
    pitch_jitter_deg: float = 0.0
    """...and tilted up to this much up or down (degrees). 0 (both): every view from ``camera`` exactly."""

    def key(self) -> str:
        d = asdict(self)
        for k in ("height_jitter_m", "pitch_jitter_deg"):  # added later: pools made without them keep their key
            if d[k] == 0.0:
                del d[k]
        return hashlib.sha256(json.dumps({"v": POOL_VERSION, **d}, sort_keys=True).encode()).hexdigest()[:12]


class ViewPool(NamedTuple):
    """The views of one scene: ``rgb`` (V, H, W, 3) uint8, ``depth`` (V, H, W) float32, ``T`` (V, 4, 4) camera
    to world, ``hfov`` (V,), ``goal`` (V,) the index of the view's goal view (itself for a goal view),
    ``geodesic`` (V,) metres to that goal (0 for goal views), ``part`` (V,) the part index (-1 for goal
    views)."""

    rgb: np.ndarray
    depth: np.ndarray
    T: np.ndarray
    hfov: np.ndarray
    goal: np.ndarray
    geodesic: np.ndarray
    part: np.ndarray

    def label(self, obs: int, goal: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(t, R, v*) of goal view ``goal`` seen from view ``obs`` (from the stored depth)."""
        from ..sim.labels import relative_pose, visibility

        rp = relative_pose(self.T[obs], self.T[goal])
        vis = visibility(
            self.depth[goal], float(self.hfov[goal]), self.T[goal], self.depth[obs], float(self.hfov[obs]), self.T[obs]
        )
        return rp.t, rp.R, vis.v


def _goal_yaw(renderer, rng, x, z) -> float:
    yaw = float(rng.uniform(-math.pi, math.pi))
    for _ in range(10):
        d = renderer.render(Pose2D(x, z, yaw), CameraConfig(width_px=32, height_px=32)).depth
        if float(np.median(d)) >= 0.75:
            break
        yaw = float(rng.uniform(-math.pi, math.pi))
    return yaw


def _has_goal_objects(scene) -> bool:
    """Whether ``scene`` holds furniture an Instance-ImageNav goal view can be aimed at."""
    from ..sim.episodes import INSTANCE_CATEGORIES

    return any(o.category in INSTANCE_CATEGORIES for o in scene.objects)


def _object_goal(renderer, scene, rng):
    """An ``object`` goal camera (``sim.episodes.object_camera``) whose view shows its object, or None."""
    from ..sim.episodes import INSTANCE_CATEGORIES, object_camera, object_coverage

    objs = [o for o in scene.objects if o.category in INSTANCE_CATEGORIES]
    if not objs:
        raise PoolError(f"scene '{scene.scene_id}' has no furniture for Instance-ImageNav goal views")
    obj = objs[rng.integers(len(objs))]
    aimed = object_camera(rng, scene.navgrid, obj)
    if aimed is None or object_coverage(renderer, scene, obj, aimed) < 0.05:
        return None
    return aimed


def _goal_camera(r, rng, mode: str, aimed, gx, gz, cam: CameraConfig) -> tuple[CameraConfig, float, float]:
    """The goal view's camera, yaw and pitch (degrees): aimed at the object (``aimed``, mode object), an
    Instance-ImageNav camera (its own field of view, height and pitch), or the agent's own camera."""
    if mode == "object":
        _, _, ghfov, gh, gyaw, gpitch = aimed
        gcam = CameraConfig(width_px=cam.width_px, height_px=cam.height_px, hfov_deg=ghfov, height_m=gh)
        return gcam, gyaw, gpitch
    gyaw = _goal_yaw(r, rng, float(gx), float(gz))
    if mode == "instance":
        gcam = CameraConfig(
            width_px=cam.width_px,
            height_px=cam.height_px,
            hfov_deg=float(rng.uniform(40, 90)),
            height_m=float(rng.uniform(0.8, 1.6)),
        )
        return gcam, gyaw, float(rng.uniform(-20, 10))
    return cam, gyaw, cam.pitch_deg


def _path_views(rng, config: PoolConfig, path, d: np.ndarray, gx, gz, floor_y: float) -> list[tuple]:
    """Views along the path, ``views_per_part`` in each part of ``PARTS`` (by the geodesic distance ``d`` of
    the path's points to the goal), as (camera-to-world, distance, part): a share looking towards the goal,
    the rest anywhere, the camera's height and pitch jittered where the config says so."""
    cam = config.camera
    views = []
    for k, (lo, hi) in enumerate(PARTS):
        on = np.nonzero((d > lo if k else d >= lo) & (d <= hi))[0]
        if len(on) == 0:
            continue
        for i in rng.choice(on, size=min(config.views_per_part, len(on)), replace=False):
            px, pz = (float(v) for v in path[i])
            if rng.random() < config.toward_goal_prob:
                yaw = math.atan2(-(gx - px), -(gz - pz)) + float(rng.uniform(-math.pi / 4, math.pi / 4))
            else:
                yaw = float(rng.uniform(-math.pi, math.pi))
            h, pitch = cam.height_m, cam.pitch_deg
            if config.height_jitter_m or config.pitch_jitter_deg:  # (drawn only then: old pools stay the same)
                h += float(rng.uniform(-config.height_jitter_m, config.height_jitter_m))
                pitch += float(rng.uniform(-config.pitch_jitter_deg, config.pitch_jitter_deg))
            views.append((camera_to_world(px, pz, yaw, h, math.radians(pitch), floor_y), float(d[i]), k))
    return views


def render_pool(scene, config: PoolConfig, seed: int) -> ViewPool:
    """Draw and render the views of one scene (module docstring)."""
    from ..sim.render import Renderer

    if config.goal_camera not in GOAL_CAMERAS:
        raise ValueError(f"goal_camera '{config.goal_camera}' is not one of {', '.join(GOAL_CAMERAS)}")
    grid = scene.navgrid
    r = Renderer(scene)
    rng = np.random.default_rng(np.random.SeedSequence([0x9A1, int(seed)]))
    cam = config.camera
    rgb, depth, Ts, hfov, goal_of, geo, part = [], [], [], [], [], [], []
    has_objects = _has_goal_objects(scene)
    tries = 0
    while len({g for g in goal_of}) < config.goals and tries < 50 * config.goals:
        tries += 1
        mode = config.goal_camera
        if mode == "mixed":
            mode = "object" if rng.random() < 0.5 else "agent"
            if mode == "object" and not has_objects:  # a bare scene (v3's floor plans): the agent's goal views
                mode = "agent"
        if mode == "object":
            aimed = _object_goal(r, scene, rng)
            if aimed is None:
                continue
            gx, gz = aimed[0], aimed[1]
        else:
            gx, gz = grid.sample_navigable(rng, 1)[0]
        field_ = grid.geodesic_field(gx, gz)
        cand = np.argwhere((field_ >= config.min_path_m) & (field_ <= config.max_path_m) & grid.navigable)
        if len(cand) == 0:
            continue
        sx, sz = grid.spec.cell_to_world(*cand[rng.integers(len(cand))])
        path = grid.shortest_path(sx, sz, gx, gz)
        if len(path) < 2:
            continue
        d = np.array([grid.sample_field(field_, float(px), float(pz)) for px, pz in path])
        gcam, gyaw, gpitch = _goal_camera(r, rng, mode, aimed if mode == "object" else None, gx, gz, cam)
        g_index = len(Ts)
        Tg = camera_to_world(float(gx), float(gz), gyaw, gcam.height_m, math.radians(gpitch), grid.floor_y)
        f = r.render_T(Tg, gcam)
        rgb.append(f.rgb), depth.append(f.depth), Ts.append(Tg), hfov.append(gcam.hfov_deg)
        goal_of.append(g_index), geo.append(0.0), part.append(-1)
        views = _path_views(rng, config, path, d, gx, gz, grid.floor_y)
        frames = r.render_batch_T(np.stack([v[0] for v in views]), cam) if views else []
        for (T, dist, k), fr in zip(views, frames):
            rgb.append(fr.rgb), depth.append(fr.depth), Ts.append(T), hfov.append(cam.hfov_deg)
            goal_of.append(g_index), geo.append(dist), part.append(k)
    if not Ts:
        raise PoolError(
            f"scene '{scene.scene_id}' has no start/goal pair {config.min_path_m}-{config.max_path_m} m apart"
        )
    return ViewPool(
        np.stack(rgb),
        np.stack(depth).astype(np.float32),
        np.stack(Ts),
        np.array(hfov, np.float32),
        np.array(goal_of),
        np.array(geo, np.float32),
        np.array(part, np.int8),
    )


def cache_dir() -> Path:
    return Path(os.environ.get("ANS_DEBIT_CACHE", Path.home() / ".cache" / "ans-debit")) / "pools"


def pool_path(scene, config: PoolConfig, seed: int) -> Path:
    return cache_dir() / config.key() / f"{scene.digest()}-{int(seed)}.npz"


def load_pool(scene, config: PoolConfig, seed: int, use_cache: bool = True) -> ViewPool:
    """The pool of ``scene`` from the cache, rendering (and caching) it if it is not there."""
    path = pool_path(scene, config, seed)
    if use_cache and path.is_file():
        try:
            with np.load(path) as z:
                return ViewPool(*(z[f] for f in ViewPool._fields))
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry is rendered again
    pool = render_pool(scene, config, seed)
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npz")  # (processes that render the same pool at once)
        np.savez(tmp, **pool._asdict())
        os.replace(tmp, path)
    return pool


def _pool_job(args):
    spec, config_dict, seed, up, scenes_dir, scale = args
    from ..sim.scenes import load_scene

    cfg = PoolConfig(**{**config_dict, "camera": CameraConfig(**config_dict["camera"])})
    scene = load_scene(spec, up=up, scale=scale, scenes_dir=scenes_dir)
    return spec, load_pool(scene, cfg, seed)


def build_pools(
    scenes: list[str],
    config: PoolConfig,
    seed: int,
    workers: int = 1,
    up: str = "y",
    scenes_dir=None,
    progress=None,
    scale: float = 1.0,
) -> dict[str, ViewPool]:
    """The pools of ``scenes`` (scene ids or files), rendered by ``workers`` processes; scene k uses seed
    (seed, k) so that the result does not depend on the number of workers."""
    jobs = [
        (s, asdict(config), int(np.random.SeedSequence([seed, k]).generate_state(1)[0]), up, scenes_dir, scale)
        for k, s in enumerate(scenes)
    ]
    out: dict[str, ViewPool] = {}
    if workers <= 1:
        for j in jobs:
            spec, pool = _pool_job(j)
            out[spec] = pool
            if progress:
                progress(1)
        return out
    from ..base.workers import OrderedPool, worker_signals

    with OrderedPool(workers, initializer=worker_signals, describe=lambda j: f"the view pool of '{j[0]}'") as pool:
        for spec, p in pool.imap(_pool_job, jobs):
            out[spec] = p
            if progress:
                progress(1)
    return out


# ------------------------------------------------------------------------------------- pair sets
class PairSet(NamedTuple):
    """Fixed pairs: ``obs``/``goal`` (P, H, W, 3) uint8 images, ``t`` (P, 3), ``R`` (P, 3, 3), ``v`` (P,), ``part``
    (P,), ``geodesic`` (P,), ``scene`` (P,) index into ``scenes``, ``obs_depth`` (P, H, W) float16 (for
    predictors that have a depth sensor), ``goal_hfov`` (P,)."""

    obs: np.ndarray
    goal: np.ndarray
    t: np.ndarray
    R: np.ndarray
    v: np.ndarray
    part: np.ndarray
    geodesic: np.ndarray
    scene: np.ndarray
    obs_depth: np.ndarray
    goal_hfov: np.ndarray


def _stack(cols: dict) -> PairSet:
    """A PairSet of per-pair column lists (``PairSet._fields``)."""
    return PairSet(
        np.stack(cols["obs"]),
        np.stack(cols["goal"]),
        np.array(cols["t"], np.float32),
        np.array(cols["R"], np.float32),
        np.array(cols["v"], np.float32),
        np.array(cols["part"], np.int8),
        np.array(cols["geodesic"], np.float32),
        np.array(cols["scene"], np.int32),
        np.stack(cols["obs_depth"]),
        np.array(cols["goal_hfov"], np.float32),
    )


def pairs_from_pools(pools: dict[str, ViewPool], n: int, seed: int) -> tuple[PairSet, list[str]]:
    """``n`` (view, goal view) pairs spread evenly over the pools (the paper's pairs: each view with its own
    goal), in a seeded order."""
    rng = np.random.default_rng(np.random.SeedSequence([0x9A2, int(seed)]))
    scenes = list(pools)
    cands = [(si, i) for si, s in enumerate(scenes) for i in np.nonzero(pools[s].part >= 0)[0]]
    if len(cands) < n:
        raise PoolError(f"the pools hold {len(cands)} views; ask for at most {len(cands)} pairs or render more goals")
    # round robin over scenes, random within each
    by = {si: [c for c in cands if c[0] == si] for si in range(len(scenes))}
    for si in by:
        rng.shuffle(by[si])
    order, k = [], 0
    while len(order) < n:
        for si in range(len(scenes)):
            if k < len(by[si]) and len(order) < n:
                order.append(by[si][k])
        k += 1
    cols = {f: [] for f in PairSet._fields}
    for si, i in order:
        p = pools[scenes[si]]
        g = int(p.goal[i])
        t, R, v = p.label(int(i), g)
        cols["obs"].append(p.rgb[i]), cols["goal"].append(p.rgb[g]), cols["t"].append(t), cols["R"].append(R)
        cols["v"].append(v), cols["part"].append(int(p.part[i])), cols["geodesic"].append(float(p.geodesic[i]))
        cols["scene"].append(si), cols["obs_depth"].append(p.depth[i].astype(np.float16))
        cols["goal_hfov"].append(float(p.hfov[g]))
    return _stack(cols), scenes


def negatives_from_pools(pools: dict[str, ViewPool], n: int, seed: int) -> PairSet:
    """``n`` same-apartment negatives spread evenly over the pools: a view of one path with the goal view of
    another path of the same apartment, kept when neither sees the other (v* = 0 both ways), so that the
    pair shares the apartment's wallpapers, floors and furniture and nothing else. ``part`` is -1 and
    ``geodesic`` NaN (the goal is not on the view's path); t, R are the true relative pose."""
    from ..sim.labels import visibility

    rng = np.random.default_rng(np.random.SeedSequence([0x9A3, int(seed)]))
    scenes = list(pools)
    queues = []
    for s in scenes:
        p = pools[s]
        goals = np.nonzero(p.part < 0)[0]
        cand = [(int(i), int(g)) for i in np.nonzero(p.part >= 0)[0] for g in goals if g != p.goal[i]]
        queues.append([cand[k] for k in rng.permutation(len(cand))])
    cols = {f: [] for f in PairSet._fields}
    pos = [0] * len(scenes)
    while len(cols["v"]) < n:
        took = False
        for si, s in enumerate(scenes):
            p, q = pools[s], queues[si]
            while pos[si] < len(q) and len(cols["v"]) < n:
                i, g = q[pos[si]]
                pos[si] += 1
                a = (p.depth[i], float(p.hfov[i]), p.T[i])
                b = (p.depth[g], float(p.hfov[g]), p.T[g])
                if visibility(*b, *a).v > 0 or visibility(*a, *b).v > 0:
                    continue
                t, R, _ = p.label(i, g)
                cols["obs"].append(p.rgb[i]), cols["goal"].append(p.rgb[g]), cols["t"].append(t)
                cols["R"].append(R), cols["v"].append(0.0), cols["part"].append(-1)
                cols["geodesic"].append(np.nan), cols["scene"].append(si)
                cols["obs_depth"].append(p.depth[i].astype(np.float16)), cols["goal_hfov"].append(float(p.hfov[g]))
                took = True
                break
        if not took:
            break  # every candidate tried
    if not cols["v"]:
        raise PoolError("no same-apartment negatives: every scene has a single path; render more goals per scene")
    return _stack(cols)


def pairs_sha256(ps: PairSet) -> str:
    h = hashlib.sha256()
    for f in ("obs", "goal", "t", "R", "v", "part"):
        h.update(np.ascontiguousarray(getattr(ps, f)).tobytes())
    return h.hexdigest()


def write_pair_set(out: Path, ps: PairSet, scenes: list[str], meta: dict, negatives: PairSet | None = None) -> dict:
    """``pairs.npz``, ``pairs.json`` and ``pairs.png`` in ``out`` (written atomically, one by one), and the
    same-apartment negatives in ``negatives.npz`` if given (``negatives_from_pools``; not in the content
    hash, which stays that of the pairs)."""
    from viz.figures import pairs_histogram

    out.mkdir(parents=True, exist_ok=True)
    if negatives is not None:
        tmp = out / "negatives.tmp.npz"
        np.savez_compressed(tmp, **negatives._asdict())
        os.replace(tmp, out / "negatives.npz")
        meta = {**meta, "same_apartment_negatives": len(negatives.v)}
    tmp = out / "pairs.tmp.npz"
    np.savez_compressed(tmp, **ps._asdict())
    os.replace(tmp, out / "pairs.npz")
    counts = {name: int((ps.part == k).sum()) for k, name in enumerate(PART_NAMES)}
    doc = {
        **meta,
        "pairs": len(ps.v),
        "scenes": scenes,
        "per_part": counts,
        "sha256": pairs_sha256(ps),
        "v_mean": float(ps.v.mean()),
        "v_positive_fraction": float((ps.v > 0.1).mean()),
    }
    tmpj = out / "pairs.json.tmp"
    tmpj.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmpj, out / "pairs.json")
    pairs_histogram(out / "pairs.png", ps.v, ps.geodesic, ps.part, PART_NAMES)
    return doc


def read_pair_set(folder: str | Path) -> tuple[PairSet, dict]:
    folder = Path(folder)
    try:
        meta = json.loads((folder / "pairs.json").read_text())
        with np.load(folder / "pairs.npz") as z:
            ps = PairSet(*(z[f] for f in PairSet._fields))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"'{folder}' is not a pair set made by 'ans-debit pairs make' ({e})") from None
    return ps, meta


def read_negatives(folder: str | Path) -> PairSet | None:
    """The same-apartment negatives of a pair set folder; None for a pair set made without them."""
    path = Path(folder) / "negatives.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return PairSet(*(z[f] for f in PairSet._fields))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"'{path}' is not a negatives file written by 'ans-debit pairs make' ({e})") from None
