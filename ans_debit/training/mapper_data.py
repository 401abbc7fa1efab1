"""The mapper trainer's data (``ans_debit.training.mapper``): the views of chunk c (``render_pool``'s views along
shortest paths, each with its depth image and its labels: the depth projection, or the true occupancy
the camera sees, ``visible``, or could anticipate, ``anticipated``), the held-out frames, and the per-frame
metrics (``frame_metrics``: per channel IoU and F1, and IndoLayout's mIoU) that ``eval mapper`` reports too."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .pairs import PoolConfig


@dataclass(frozen=True)
class MapperDataConfig:
    scenes_per_chunk: int = 2
    steps_per_chunk: int = 20
    goals: int = 16
    """Paths per scene (each 10 views and its goal view: 176 frames a scene)."""
    mix_chunks: int = 4
    workers: int = 1
    prefetch: int = 2
    val_scenes: int = 4
    val_frames: int = 400
    label: str = "depth"
    """The patch the ans and bev designs learn (``ans_debit.sim.occupancy_labels.LABELS``): depth (the depth
    projection), visible (the true occupancy of what the camera sees) or anticipated (the true occupancy of
    the field of view, hidden cells too). The depth design learns depth whatever this says."""
    aux_label: str = ""
    """A second label (one of ``LABELS``) whose obstacle channel the loss also learns
    (``MapperTrainConfig.aux_weight``); the held-out figures are given against it too (``aux_*``)."""
    camera: dict = field(default_factory=lambda: asdict(PoolConfig().camera))
    v2_share: float = 0.0
    """The share of training scenes from generator v2 (``sim.procedural_v2``: more layouts, surfaces, clutter
    and light), the rest from v1; its val frames then come from both generators' val scenes, half each."""
    v3_share: float = 0.0
    """The share from generator v3 (``sim.procedural_v3``: plain interiors); ``v2_share + v3_share`` at most 1.
    The val frames stay v1's (and v2's with ``v2_share``)."""
    v4_share: float = 0.0
    """The share from generator v4 (``sim.procedural_v4``: scanned floor plans extruded as ROS maps);
    ``v2_share + v3_share + v4_share`` at most 1."""
    scenes: str = ""
    """Train on these meshes instead (comma-separated files: a user's own scans; labels from their geometry),
    with ``scenes_up`` and ``scenes_scale``."""
    scenes_up: str = "y"
    scenes_scale: float = 1.0
    height_jitter_m: float = 0.0
    """Training views from a camera up to this much higher or lower than the mapper's (``PoolConfig``)..."""
    pitch_jitter_deg: float = 0.0
    """...and tilted up to this much (degrees)."""
    image_noise: float = 0.0
    """The probability of each camera degradation (``sim.augment``: blur, exposure, white balance, sensor noise,
    compression) on a training frame (held-out frames stay clean); 0: the renders as they are."""

    def check(self) -> MapperDataConfig:
        from ..sim.occupancy_labels import LABELS

        if not 0.0 <= self.v2_share <= 1.0:
            raise ValueError(f"--v2-share {self.v2_share} is outside [0, 1]")
        if not 0.0 <= self.v3_share <= 1.0 - self.v2_share:
            raise ValueError(f"--v3-share {self.v3_share} is outside [0, 1 - --v2-share]")
        if not 0.0 <= self.v4_share <= 1.0 - self.v2_share - self.v3_share + 1e-9:
            raise ValueError(f"--v4-share {self.v4_share} is outside [0, 1 - --v2-share - --v3-share]")
        if not 0.0 <= self.image_noise <= 1.0:
            raise ValueError(f"--image-noise {self.image_noise} is outside [0, 1]")
        if self.height_jitter_m < 0 or self.pitch_jitter_deg < 0:
            raise ValueError("--height-jitter-m and --pitch-jitter-deg must be at least 0")
        for f in self.scene_files:
            if not Path(f).is_file():
                raise ValueError(f"--scenes: '{f}' does not exist")
        if self.label not in LABELS:
            raise ValueError(f"--label '{self.label}' is not one of {', '.join(LABELS)}")
        if self.aux_label and self.aux_label not in LABELS:
            raise ValueError(f"--aux-label '{self.aux_label}' is not one of {', '.join(LABELS)}")
        if self.aux_label == self.label:
            raise ValueError(f"--aux-label '{self.aux_label}' is --label already; choose another or leave it out")
        return self

    @property
    def extra_labels(self) -> tuple[str, ...]:
        return (self.aux_label,) if self.aux_label else ()

    @property
    def scene_files(self) -> tuple[str, ...]:
        return tuple(x.strip() for x in self.scenes.split(",") if x.strip())


def _pool_config(data: MapperDataConfig, held_out: bool = False) -> PoolConfig:
    """The views of a training scene (with the camera's jitter; none for ``held_out`` frames); a user's meshes
    take paths from 2 m on (a room may hold no pair 4.5 m apart)."""
    from ..sim.camera import CameraConfig

    jitter = {} if held_out else {"height_jitter_m": data.height_jitter_m, "pitch_jitter_deg": data.pitch_jitter_deg}
    near = {"min_path_m": 2.0} if data.scene_files else {}
    return PoolConfig(goals=data.goals, camera=CameraConfig(**data.camera), **jitter, **near)


def ego_labels(scene, pool, camera, name: str) -> np.ndarray:
    """(N, 2, V, V) uint8 label patches ``name`` (``MapperDataConfig.label``) of a scene's rendered views."""
    from mapping.projection import MapperConfig, project_depth

    from ..sim.occupancy_labels import occupancy_label

    if name == "depth":
        pitch, height = math.radians(camera.pitch_deg), camera.height_m
        each = [(height, pitch)] * len(pool.depth)
        if not np.allclose(pool.T[:, 1, 3] - scene.floor_y, height) or not np.allclose(
            pool.T[:, 1, 2], math.sin(pitch)
        ):
            each = [(float(T[1, 3] - scene.floor_y), math.asin(float(T[1, 2]))) for T in pool.T]  # jittered views
        maps = [
            project_depth(d, float(h), hm, MapperConfig(), pm) for d, h, (hm, pm) in zip(pool.depth, pool.hfov, each)
        ]
    else:
        grid = scene.navgrid
        maps = [occupancy_label(grid, d, T, float(h), name) for d, T, h in zip(pool.depth, pool.T, pool.hfov)]
    return np.stack([np.stack(m) for m in maps]).astype(np.uint8)


def frames_of_scene(
    scene_id: str, data: MapperDataConfig, seed: int, extra_labels: tuple[str, ...] = (), held_out: bool = False
) -> dict:
    """rgb (N, H, W, 3) uint8, depth (N, H, W) float16 and ego (N, 2, V, V) uint8 (the ``data.label`` patch)
    of one scene, and ``ego_<name>`` for each of ``extra_labels``. Training frames (not ``held_out``) come from
    the jittered camera and are degraded (``data.image_noise``); labels are those of the true views."""
    from ..sim.augment import degrade
    from ..sim.scenes import load_scene
    from .pairs import render_pool

    scene = load_scene(scene_id, up=data.scenes_up, scale=data.scenes_scale)
    pool = render_pool(scene, _pool_config(data, held_out), seed)
    cam = _pool_config(data).camera
    rgb = pool.rgb
    if data.image_noise > 0 and not held_out:
        rng = np.random.default_rng(np.random.SeedSequence([0xA06, int(seed)]))
        rgb = np.stack([degrade(f, rng, data.image_noise) for f in rgb])
    out = {"rgb": rgb, "depth": pool.depth.astype(np.float16), "ego": ego_labels(scene, pool, cam, data.label)}
    for name in extra_labels:
        out[f"ego_{name}"] = out["ego"] if name == data.label else ego_labels(scene, pool, cam, name)
    return out


def chunk_scenes(
    seed: int,
    c: int,
    n: int,
    v2_share: float = 0.0,
    files: tuple[str, ...] = (),
    v3_share: float = 0.0,
    v4_share: float = 0.0,
) -> list[str]:
    from ..sim.scenes import training_scenes

    return training_scenes(0x3A9, seed, c, n, v2_share, files, v3_share, v4_share)


def _chunk_job(args) -> dict:
    _, seed, c, data_dict = args  # training.scaffold.ChunkStream's arguments: (task, seed, chunk, data)
    data = MapperDataConfig(**data_dict)
    scenes = chunk_scenes(seed, c, data.scenes_per_chunk, data.v2_share, data.scene_files, data.v3_share, data.v4_share)
    parts = [
        frames_of_scene(sid, data, int(np.random.SeedSequence([seed, c, k]).generate_state(1)[0]), data.extra_labels)
        for k, sid in enumerate(scenes)
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def val_frames(
    data: MapperDataConfig,
    seed: int = 0,
    split: str = "val",
    scenes: int | None = None,
    extra_labels: tuple[str, ...] = (),
    scene_ids: list[str] | None = None,
) -> dict:
    """Fixed held-out frames: ``val_frames`` drawn evenly from the first ``scenes`` apartments of ``split`` (of
    v1, and of v2 too when the run trains on it: half each), or from ``scene_ids`` (ids or files, with
    ``data.scenes_up`` and ``data.scenes_scale``); the same frames whatever the label."""
    from ..sim.scenes import split_scene_ids

    n = scenes or data.val_scenes
    if scene_ids:
        ids = list(scene_ids)
    elif data.v2_share > 0:
        v1, v2 = split_scene_ids(split), split_scene_ids(split, "v2")
        ids = [x for pair in zip(v1, v2) for x in pair][:n]
    else:
        ids = split_scene_ids(split)[:n]
    parts = [frames_of_scene(sid, data, 7000 + seed + k, extra_labels, held_out=True) for k, sid in enumerate(ids)]
    allf = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    n = len(allf["rgb"])
    idx = np.sort(np.random.default_rng(np.random.SeedSequence([0xEA2, seed])).permutation(n)[: data.val_frames])
    return {k: v[idx] for k, v in allf.items()}


# ------------------------------------------------------------------------------------------ metrics
def frame_metrics(pred: np.ndarray, true: np.ndarray) -> dict:
    """Per-frame IoU and F1 (module docstring) of predicted and true patches (N, 2, V, V) in {0, 1}."""
    p, t = pred.astype(bool), true.astype(bool)
    chans = {
        "obstacle": (p[:, 0], t[:, 0]),
        "explored": (p[:, 1], t[:, 1]),
        "free": (p[:, 1] & ~p[:, 0], t[:, 1] & ~t[:, 0]),
    }
    out: dict = {"frames": int(len(p))}
    for name, (a, b) in chans.items():
        inter = (a & b).sum((1, 2)).astype(np.float64)
        union = (a | b).sum((1, 2)).astype(np.float64)
        size = a.sum((1, 2)) + b.sum((1, 2)).astype(np.float64)
        ok = union > 0
        out[f"{name}_iou"] = float((inter[ok] / union[ok]).mean()) if ok.any() else float("nan")
        out[f"{name}_f1"] = float((2 * inter[ok] / size[ok]).mean()) if ok.any() else float("nan")
    out["miou"] = (out["free_iou"] + out["obstacle_iou"]) / 2
    return out


def predict_frames(model, rgb: np.ndarray, batch: int = 32) -> np.ndarray:
    """(N, 2, V, V) uint8 patches of uint8 frames."""
    model.eval()
    out = []
    for s in range(0, len(rgb), batch):
        out += [np.stack(e) for e in model.predict(rgb[s : s + batch])]
    return np.stack(out).astype(np.uint8)
