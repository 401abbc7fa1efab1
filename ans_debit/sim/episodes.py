"""Episodes: generation from a seed and the habitat dataset format (read and write).

Habitat format (gzip JSON): ``{"episodes": [...]}`` or a bare list (the Mezghani et al. ImageNav sets),
each episode with ``episode_id`` (str or int), ``scene_id``, ``start_position`` [x, y, z],
``start_rotation`` [x, y, z, w], ``goals`` [{``position``, ``radius``}], ``info``
{``geodesic_distance``, ...}. ans-debit adds to ``goals[0]``: ``rotation`` (the goal camera's yaw, a
quaternion) and, for Instance-ImageNav, ``object_id``, ``object_category`` and ``camera``
{``hfov_deg``, ``height_m``, ``pitch_deg``}. An episode with no goal rotation gets a yaw drawn from the
CRC32 of its id (stable across runs and machines, unlike Python's ``hash``).

Generation (ImageNav). Start and goal are uniform navigable points; a pair is kept if its geodesic
distance falls in the wanted difficulty bin (easy 1.5-3 m, medium 3-5 m, hard 5-10 m). Pairs that are
almost straight (geodesic / euclidean < 1.1) are rejected with probability 0.8, as habitat's generator
keeps mostly winding pairs. Start yaw and goal yaw are uniform; a goal yaw whose view is mostly closer
than 0.75 m (a camera pressed to a wall) is redrawn up to 10 times. Instance-ImageNav goals are a piece
of furniture seen by a camera of another FOV (40-90 deg) and height (0.8-1.6 m) from 1.0-2.5 m away; the
episode's distance is the geodesic distance to the object's footprint.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapping.frames import Pose2D, camera_to_world, quat_to_yaw, yaw_to_quat

DIFFICULTY_BINS = {"easy": (1.5, 3.0), "medium": (3.0, 5.0), "hard": (5.0, 10.0), "extra": (10.0, 15.0)}
DEFAULT_BINS = ("easy", "medium", "hard")
SUCCESS_DISTANCE_M = 1.0


class EpisodeFileError(ValueError):
    """An episode file that cannot be used (the message says why and what to do)."""


@dataclass
class Episode:
    """One navigation episode in world coordinates (``mapping.frames``)."""

    episode_id: str
    scene_id: str
    start_position: list[float]
    start_rotation: list[float]
    goal_position: list[float]
    goal_rotation: list[float]
    geodesic_distance: float
    euclidean_distance: float = float("nan")
    difficulty: str = "unknown"
    goal_radius: float | None = None
    goal_object_id: int | None = None
    goal_object_category: str | None = None
    goal_camera: dict | None = None
    info: dict = field(default_factory=dict)

    @property
    def start_pose(self) -> Pose2D:
        return Pose2D(float(self.start_position[0]), float(self.start_position[2]), quat_to_yaw(self.start_rotation))

    @property
    def goal_pose(self) -> Pose2D:
        return Pose2D(float(self.goal_position[0]), float(self.goal_position[2]), quat_to_yaw(self.goal_rotation))

    @property
    def is_instance(self) -> bool:
        return self.goal_object_id is not None

    def to_habitat(self) -> dict:
        goal = {
            "position": [float(v) for v in self.goal_position],
            "radius": self.goal_radius,
            "rotation": [float(v) for v in self.goal_rotation],
        }
        if self.is_instance:
            goal.update(
                object_id=int(self.goal_object_id), object_category=self.goal_object_category, camera=self.goal_camera
            )
        info = dict(self.info)
        info.update(
            geodesic_distance=float(self.geodesic_distance),
            euclidean_distance=float(self.euclidean_distance),
            difficulty=self.difficulty,
        )
        return {
            "episode_id": self.episode_id,
            "scene_id": self.scene_id,
            "start_position": [float(v) for v in self.start_position],
            "start_rotation": [float(v) for v in self.start_rotation],
            "info": info,
            "goals": [goal],
            "shortest_paths": None,
            "start_room": None,
        }

    @classmethod
    def from_habitat(cls, d: dict, where: str = "episode") -> Episode:
        if not isinstance(d, dict):
            raise EpisodeFileError(f"{where}: an episode must be a JSON object, not {type(d).__name__}")
        try:
            eid = str(d["episode_id"])
            goals = d["goals"]
            if not goals:
                raise EpisodeFileError(f"{where}: episode {eid} has no goals")
            g = goals[0]
            info = dict(d.get("info") or {})
            start_rot = [float(v) for v in d["start_rotation"]]
            if len(start_rot) != 4:
                raise EpisodeFileError(f"{where}: episode {eid}: start_rotation must be a quaternion [x, y, z, w]")
            rot = g.get("rotation")
            if rot is None:
                yaw = (zlib.crc32(eid.encode()) / 2**32) * 2 * math.pi - math.pi
                rot = yaw_to_quat(yaw)
            geo = info.get("geodesic_distance")
            geo = float(geo) if geo is not None else float("nan")
            diff = info.get("difficulty")
            if diff is None:
                diff = difficulty_of(geo)
            start = [float(v) for v in d["start_position"]]
            goal = [float(v) for v in g["position"]]
            if len(start) != 3 or len(goal) != 3:
                raise EpisodeFileError(f"{where}: episode {eid}: positions must be [x, y, z]")
            return cls(
                episode_id=eid,
                scene_id=str(d["scene_id"]),
                start_position=start,
                start_rotation=start_rot,
                goal_position=goal,
                goal_rotation=[float(v) for v in rot],
                geodesic_distance=geo,
                euclidean_distance=float(info.get("euclidean_distance", math.dist(start[::2], goal[::2]))),
                difficulty=str(diff),
                goal_radius=g.get("radius"),
                goal_object_id=g.get("object_id"),
                goal_object_category=g.get("object_category"),
                goal_camera=g.get("camera"),
                info={
                    k: v for k, v in info.items() if k not in ("geodesic_distance", "euclidean_distance", "difficulty")
                },
            )
        except EpisodeFileError:
            raise
        except (KeyError, TypeError, ValueError) as e:
            raise EpisodeFileError(
                f"{where}: malformed episode ({type(e).__name__}: {e}); habitat episodes need "
                f"episode_id, scene_id, start_position, start_rotation and goals"
            ) from None


def difficulty_of(geodesic_m: float) -> str:
    for name, (lo, hi) in DIFFICULTY_BINS.items():
        if lo <= geodesic_m < hi:
            return name
    return "unknown"


# ------------------------------------------------------------------------------------------- I/O
def read_episode_items(path: str | Path) -> list:
    """The raw episode entries of a habitat episode file (gzip or plain JSON; ``{"episodes": [...]}`` or
    a bare list), unparsed."""
    path = Path(path)
    if path.is_dir():
        raise EpisodeFileError(f"episode file '{path}' is a directory; give a habitat episode file (.json or .json.gz)")
    if not path.is_file():
        raise EpisodeFileError(f"episode file '{path}' does not exist")
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        data = json.loads(raw.decode("utf-8"))
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError, gzip.BadGzipFile, zlib.error) as e:
        raise EpisodeFileError(f"episode file '{path}' is not (gzipped) JSON: {e}") from None
    if isinstance(data, dict):
        if "episodes" not in data:
            raise EpisodeFileError(f"episode file '{path}' is a JSON object without an 'episodes' list")
        items = data["episodes"]
    elif isinstance(data, list):
        items = data
    else:
        raise EpisodeFileError(f"episode file '{path}' holds neither a list nor {{'episodes': [...]}}")
    if not isinstance(items, list):
        raise EpisodeFileError(f"episode file '{path}': 'episodes' is not a list")
    if not items:
        raise EpisodeFileError(f"episode file '{path}' holds no episodes")
    return items


def read_episodes(path: str | Path) -> list[Episode]:
    """Read a habitat episode file (see ``read_episode_items``); the first malformed entry is an error."""
    items = read_episode_items(path)
    return [Episode.from_habitat(d, where=f"{path} [{i}]") for i, d in enumerate(items)]


def write_episodes(episodes: list[Episode], path: str | Path) -> None:
    """Write ``{"episodes": [...]}`` atomically (gzip if the name ends in .gz)."""
    path = Path(path)
    data = json.dumps({"episodes": [e.to_habitat() for e in episodes]}, separators=(",", ":")).encode()
    if path.suffix == ".gz":
        data = gzip.compress(data, mtime=0)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def episodes_info(episodes: list[Episode]) -> dict:
    """Counts, scenes, difficulty histogram and geodesic statistics."""
    geo = np.array([e.geodesic_distance for e in episodes], float)
    eu = np.array([e.euclidean_distance for e in episodes], float)
    fin = np.isfinite(geo)
    ratio = geo[fin & (eu > 0)] / eu[fin & (eu > 0)]
    stats = {}
    if fin.any():
        g = geo[fin]
        stats = {"min": float(g.min()), "mean": float(g.mean()), "median": float(np.median(g)), "max": float(g.max())}
    return {
        "count": len(episodes),
        "scenes": dict(sorted(Counter(e.scene_id for e in episodes).items())),
        "num_scenes": len({e.scene_id for e in episodes}),
        "difficulty": dict(sorted(Counter(e.difficulty for e in episodes).items())),
        "instance_goals": sum(e.is_instance for e in episodes),
        "geodesic_distance_m": stats,
        "geodesic_to_euclidean_ratio": (
            {"mean": float(ratio.mean()), "frac_ge_1.1": float((ratio >= 1.1).mean())} if len(ratio) else {}
        ),
    }


# ------------------------------------------------------------------------------------- generation
@dataclass(frozen=True)
class EpisodeGenConfig:
    """Episode generation (see the module docstring)."""

    bins: tuple[str, ...] = DEFAULT_BINS
    """Difficulty bins to draw from, equally often."""
    min_ratio: float = 1.1
    """Geodesic / euclidean ratio under which a pair is 'straight'."""
    straight_reject_prob: float = 0.8
    """Probability of rejecting a straight pair."""
    min_goal_view_depth_m: float = 0.75
    """Redraw a goal yaw whose median view depth is below this."""
    max_tries_per_episode: int = 400
    """Give up on a bin after this many start draws."""


def _check_bins(bins) -> None:
    for b in bins:
        if b not in DIFFICULTY_BINS:
            raise ValueError(f"unknown difficulty bin '{b}'; choose from {', '.join(DIFFICULTY_BINS)}")


def _goal_view_ok(renderer, pose: Pose2D, min_depth: float) -> bool:
    if renderer is None:
        return True
    from .render import CameraConfig

    d = renderer.render(pose, CameraConfig(width_px=32, height_px=32)).depth
    return float(np.median(d)) >= min_depth


def generate_episodes(
    scene,
    n: int,
    seed: int,
    config: EpisodeGenConfig = EpisodeGenConfig(),
    renderer=None,
    id_prefix: str = "",
    progress=None,
) -> list[Episode]:
    """``n`` ImageNav episodes in ``scene``, spread over ``config.bins`` in turn, all from ``seed``
    (``progress(1)`` is called after each episode)."""
    _check_bins(config.bins)
    grid = scene.navgrid
    rng = np.random.default_rng(np.random.SeedSequence([0xE915, int(seed)]))
    fy = grid.floor_y
    out: list[Episode] = []
    for i in range(n):
        name = config.bins[i % len(config.bins)]
        lo, hi = DIFFICULTY_BINS[name]
        for _ in range(config.max_tries_per_episode):
            s = grid.sample_navigable(rng, 1)[0]
            field = grid.geodesic_field(*s)
            cand = np.argwhere((field >= lo) & (field < hi) & grid.navigable)
            if len(cand) == 0:
                continue
            r, c = cand[rng.integers(len(cand))]
            gx, gz = grid.spec.cell_to_world(r, c)
            geo = grid.geodesic_distance(s[0], s[1], gx, gz)  # as the env will measure it: from the goal
            if not (lo <= geo < hi):
                continue
            eu = math.hypot(gx - s[0], gz - s[1])
            if geo / max(eu, 1e-6) < config.min_ratio and rng.random() < config.straight_reject_prob:
                continue
            gyaw = float(rng.uniform(-math.pi, math.pi))
            for _k in range(10):
                if _goal_view_ok(renderer, Pose2D(gx, gz, gyaw), config.min_goal_view_depth_m):
                    break
                gyaw = float(rng.uniform(-math.pi, math.pi))
            syaw = float(rng.uniform(-math.pi, math.pi))
            out.append(
                Episode(
                    episode_id=f"{id_prefix}{i}",
                    scene_id=scene.scene_id,
                    start_position=[float(s[0]), fy, float(s[1])],
                    start_rotation=yaw_to_quat(syaw),
                    goal_position=[float(gx), fy, float(gz)],
                    goal_rotation=yaw_to_quat(gyaw),
                    geodesic_distance=float(geo),
                    euclidean_distance=float(eu),
                    difficulty=name,
                    goal_radius=SUCCESS_DISTANCE_M,
                    info={"seed": int(seed)},
                )
            )
            if progress:
                progress(1)
            break
        else:
            raise ValueError(
                f"scene '{scene.scene_id}': no start/goal pair with geodesic distance in "
                f"[{lo}, {hi}) m after {config.max_tries_per_episode} tries (navigable area "
                f"{grid.navigable_area_m2:.1f} m^2); ask for other bins (--bins)"
            )
    return out


INSTANCE_CATEGORIES = (
    "sofa",
    "bed",
    "shelf",
    "cabinet",
    "counter",
    "bathtub",
    "desk",
    "table",
    "plant",
    "lamp",
    "picture",
)


def object_footprint(grid, obj, pad_m: float = 0.0) -> np.ndarray:
    """Grid mask of an object's axis-aligned footprint (optionally padded)."""
    spec = grid.spec
    (x0, _, z0), (x1, _, z1) = obj.lo, obj.hi
    r0, c0 = spec.world_to_cell(x0 - pad_m, z0 - pad_m)
    r1, c1 = spec.world_to_cell(x1 + pad_m, z1 + pad_m)
    m = np.zeros(spec.shape, bool)
    m[max(r0, 0) : min(r1 + 1, spec.rows), max(c0, 0) : min(c1 + 1, spec.cols)] = True
    return m


def goal_camera_pose(ep: Episode, floor_y: float) -> np.ndarray:
    """4x4 camera-to-world transform of an episode's goal camera."""
    cam = ep.goal_camera or {}
    g = ep.goal_pose
    return camera_to_world(
        g.x, g.z, g.yaw, float(cam.get("height_m", 1.25)), math.radians(float(cam.get("pitch_deg", 0.0))), floor_y
    )


def object_camera(rng: np.random.Generator, grid, obj) -> tuple[float, float, float, float, float, float] | None:
    """An Instance-ImageNav goal camera for ``obj``: a point 1.0-2.5 m from its centre in a uniform direction
    (None if not navigable), a FOV of 40-90 deg and a height of 0.8-1.6 m, aimed at the centre (yaw and
    pitch, degrees). Returns (x, z, hfov_deg, height_m, yaw, pitch_deg), world frame."""
    oc = obj.center
    ang = rng.uniform(-math.pi, math.pi)
    dist = rng.uniform(1.0, 2.5)
    cx, cz = oc[0] + dist * math.sin(ang), oc[2] + dist * math.cos(ang)
    if not grid.is_navigable(cx, cz):
        return None
    hfov = float(rng.uniform(40.0, 90.0))
    h = float(rng.uniform(0.8, 1.6))
    yaw = math.atan2(-(oc[0] - cx), -(oc[2] - cz))
    pitch = math.degrees(math.atan2(oc[1] - (grid.floor_y + h), math.hypot(oc[0] - cx, oc[2] - cz)))
    return float(cx), float(cz), hfov, h, float(yaw), float(pitch)


def object_coverage(renderer, scene, obj, cam_draw) -> float:
    """The fraction of a 48 x 48 view from ``object_camera``'s draw that shows the object."""
    from .render import CameraConfig

    cx, cz, hfov, h, yaw, pitch = cam_draw
    T = camera_to_world(cx, cz, yaw, h, math.radians(pitch), scene.navgrid.floor_y)
    cam = CameraConfig(width_px=48, height_px=48, hfov_deg=hfov)
    res = renderer.cast(np.repeat(T[None, :3, 3], 48 * 48, 0), renderer._cam_rays(cam) @ T[:3, :3].T)
    pid = res["primitive_ids"].reshape(-1)
    ok = pid < len(scene.triangles)
    return float(np.mean(ok & (scene.tri_object[np.where(ok, pid, 0)] == obj.object_id)))


def generate_instance_episodes(
    scene,
    n: int,
    seed: int,
    config: EpisodeGenConfig = EpisodeGenConfig(),
    renderer=None,
    id_prefix: str = "",
    progress=None,
) -> list[Episode]:
    """``n`` Instance-ImageNav episodes: a goal object, a goal camera looking at it, a start in a bin."""

    _check_bins(config.bins)
    grid = scene.navgrid
    objs = [o for o in scene.objects if o.category in INSTANCE_CATEGORIES]
    if not objs:
        raise ValueError(f"scene '{scene.scene_id}' has no furniture objects for Instance-ImageNav goals")
    rng = np.random.default_rng(np.random.SeedSequence([0x1115, int(seed)]))
    fy = grid.floor_y
    out: list[Episode] = []
    for i in range(n):
        name = config.bins[i % len(config.bins)]
        lo, hi = DIFFICULTY_BINS[name]
        for _ in range(config.max_tries_per_episode):
            obj = objs[rng.integers(len(objs))]
            oc = obj.center
            cam_draw = object_camera(rng, grid, obj)
            if cam_draw is None:
                continue
            cx, cz, hfov, h, yaw, pitch = cam_draw
            if renderer is not None and object_coverage(renderer, scene, obj, cam_draw) < 0.05:
                continue
            fp = object_footprint(grid, obj)
            field = grid.geodesic_field_to_mask(fp)
            cand = np.argwhere((field >= lo) & (field < hi) & grid.navigable)
            if len(cand) == 0:
                continue
            r, c = cand[rng.integers(len(cand))]
            sx, sz = grid.spec.cell_to_world(r, c)
            geo = float(field[r, c])
            syaw = float(rng.uniform(-math.pi, math.pi))
            out.append(
                Episode(
                    episode_id=f"{id_prefix}{i}",
                    scene_id=scene.scene_id,
                    start_position=[float(sx), fy, float(sz)],
                    start_rotation=yaw_to_quat(syaw),
                    goal_position=[float(cx), fy, float(cz)],
                    goal_rotation=yaw_to_quat(yaw),
                    geodesic_distance=geo,
                    euclidean_distance=float(math.hypot(oc[0] - sx, oc[2] - sz)),
                    difficulty=name,
                    goal_radius=SUCCESS_DISTANCE_M,
                    goal_object_id=int(obj.object_id),
                    goal_object_category=obj.category,
                    goal_camera={"hfov_deg": hfov, "height_m": h, "pitch_deg": float(pitch)},
                    info={"seed": int(seed)},
                )
            )
            if progress:
                progress(1)
            break
        else:
            raise ValueError(
                f"scene '{scene.scene_id}': no Instance-ImageNav episode in bin '{name}' after "
                f"{config.max_tries_per_episode} tries; ask for other bins (--bins)"
            )
    return out
