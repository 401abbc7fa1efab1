"""``ans-debit train pose``: the odometry-error estimator (``mapping.pose_estimator``) trained on simulated
trajectories.

Data. Trajectory k of chunk c runs in a training apartment drawn from (seed, c): the robot starts on a
random navigable cell and takes ``steps_per_trajectory`` actions (forward with probability 0.6, else a
turn; after a collision it turns), moving under the actuation noise and reading the odometry sensor of
``env.odometry`` (the run's noise model, LoCoBot by default). Each step gives a sample: the egocentric
patches before and after it, the sensed motion and the target, the true motion minus the sensed one. The
patches are ``patches``: the depth projection (``depth``, the ``--mapper depth`` patch) or the learned
mapper's prediction from the RGB frame (``learned``, ``mapper_checkpoint`` or the shipped mapper: the
patches ``--pose corrected`` sees in the default pipeline, as ANS trains its pose estimator). A sample
depends only on (seed, chunk, trajectory), so a resumed run repeats an uninterrupted one. Held-out samples
come from the first val apartments, with the same patches.

Run directory as ``train mapper`` (``config.json``, ``log.csv``, ``eval.csv``: RMSE of the residual in
forward and left (cm) and yaw (deg), the estimator's and the zero residual's (raw odometry), ``state``,
``model.safetensors`` + ``.json``, ``commands.txt``, ``loss.png``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..base.errors import UserError


@dataclass(frozen=True)
class PoseTrainConfig:
    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-4
    """ANS: Adam at 1e-4."""
    min_lr: float = 1e-6
    warmup_steps: int = 50
    grad_clip: float = 1.0
    seed: int = 0
    eval_every: int = 250
    ckpt_every: int = 100
    device: str = "cpu"
    threads: int = 1

    def check(self) -> PoseTrainConfig:
        for name in ("steps", "batch_size", "eval_every", "ckpt_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1")
        if not (self.lr > 0 and 0 <= self.min_lr <= self.lr):
            raise ValueError("--lr must be positive and --min-lr in [0, --lr]")
        return self


@dataclass(frozen=True)
class PoseDataConfig:
    scenes_per_chunk: int = 2
    trajectories_per_scene: int = 4
    steps_per_trajectory: int = 60
    steps_per_chunk: int = 60
    mix_chunks: int = 4
    workers: int = 1
    prefetch: int = 2
    noise_model: str = "locobot"
    noise_level: float = 1.0
    val_scenes: int = 3
    patches: str = "depth"
    """depth (the depth projection) or learned (the learned mapper's patches from RGB)."""
    mapper_checkpoint: str = ""
    """patches learned: the mapper (a file or a train run); empty: the shipped one."""
    v2_share: float = 0.0
    """The share of training scenes from generator v2 (as ``train mapper --v2-share``; val stays v1's)."""
    v3_share: float = 0.0
    """The share from generator v3 (plain interiors); ``v2_share + v3_share`` at most 1."""
    v4_share: float = 0.0
    """The share from generator v4 (scanned floor plans); ``v2_share + v3_share + v4_share`` at most 1."""

    def check(self) -> PoseDataConfig:
        if not 0.0 <= self.v2_share <= 1.0:
            raise ValueError(f"--v2-share {self.v2_share} is outside [0, 1]")
        if not 0.0 <= self.v3_share <= 1.0 - self.v2_share:
            raise ValueError(f"--v3-share {self.v3_share} is outside [0, 1 - --v2-share]")
        if not 0.0 <= self.v4_share <= 1.0 - self.v2_share - self.v3_share + 1e-9:
            raise ValueError(f"--v4-share {self.v4_share} is outside [0, 1 - --v2-share - --v3-share]")
        if self.patches not in ("depth", "learned"):
            raise ValueError(f"--patches '{self.patches}' is not one of depth, learned")
        if self.patches == "depth" and self.mapper_checkpoint:
            raise ValueError("--mapper-checkpoint is for --patches learned; drop it or pass --patches learned")
        return self


_MAPPERS: dict = {}


def _mapper(checkpoint: str):
    """The learned mapper of ``checkpoint`` (empty: the shipped one), loaded once per process."""
    if checkpoint not in _MAPPERS:
        from mapping.checkpoints import WEIGHTS, load_mapper, resolve

        _MAPPERS[checkpoint] = load_mapper(resolve(checkpoint or None, WEIGHTS / "mapper.safetensors")).eval()
    return _MAPPERS[checkpoint]


def trajectories(scene_id: str, data: PoseDataConfig, n: int, seed: int) -> dict:
    """Samples of ``n`` trajectories in one scene (module docstring)."""
    from mapping.pose_correction import relative_motion
    from mapping.projection import MapperConfig, project_depth

    from ..sim.camera import CameraConfig
    from ..sim.motion import Actuation, MotionConfig, Odometry, OdometryConfig, step
    from ..sim.render import Renderer
    from ..sim.scenes import load_scene

    scene = load_scene(scene_id)
    grid, cam, motion = scene.navgrid, CameraConfig(), MotionConfig()
    r = Renderer(scene)
    ocfg = OdometryConfig(model=data.noise_model, noise_level=data.noise_level)
    out = {"prev": [], "cur": [], "sensed": [], "target": []}
    from mapping.frames import Pose2D

    for k in range(n):
        rng = np.random.default_rng(np.random.SeedSequence([0x90, seed, k]))
        act = Actuation(ocfg, motion, np.random.default_rng(rng.integers(2**63)))
        odo = Odometry(ocfg, np.random.default_rng(rng.integers(2**63)))
        x, z = grid.sample_navigable(rng, 1)[0]
        pose = Pose2D(float(x), float(z), float(rng.uniform(-math.pi, math.pi)))
        reading = odo.reset()

        def patch(p):
            frame = r.render(p, cam)
            if data.patches == "learned":
                e = _mapper(data.mapper_checkpoint).predict(frame.rgb)
            else:
                e = project_depth(frame.depth, cam.hfov_deg, cam.height_m, MapperConfig())
            return np.stack(e).astype(np.uint8)

        prev = patch(pose)
        collided = False
        for _ in range(data.steps_per_trajectory):
            a = 2 + int(rng.integers(2)) if collided or rng.random() >= 0.6 else 1
            res = step(grid, pose, a, motion, act.sample(a))
            new_reading = odo.update(pose, res.pose, a)
            sensed = relative_motion(reading, new_reading)
            true = relative_motion(pose, res.pose)
            cur = patch(res.pose)
            out["prev"].append(prev), out["cur"].append(cur)
            out["sensed"].append(sensed)
            out["target"].append(
                (true[0] - sensed[0], true[1] - sensed[1], math.remainder(true[2] - sensed[2], 2 * math.pi))
            )
            pose, reading, prev, collided = res.pose, new_reading, cur, res.collided
    return {
        "prev": np.stack(out["prev"]),
        "cur": np.stack(out["cur"]),
        "sensed": np.array(out["sensed"], np.float32),
        "target": np.array(out["target"], np.float32),
    }


def chunk_scenes(
    seed: int, c: int, n: int, v2_share: float = 0.0, v3_share: float = 0.0, v4_share: float = 0.0
) -> list[str]:
    from ..sim.scenes import training_scenes

    return training_scenes(0x5E5, seed, c, n, v2_share, v3_share=v3_share, v4_share=v4_share)


def _chunk_job(args) -> dict:
    _, seed, c, data_dict = args  # training.scaffold.ChunkStream's arguments: (task, seed, chunk, data)
    data = PoseDataConfig(**data_dict)
    parts = [
        trajectories(
            sid, data, data.trajectories_per_scene, int(np.random.SeedSequence([seed, c, k]).generate_state(1)[0])
        )
        for k, sid in enumerate(
            chunk_scenes(seed, c, data.scenes_per_chunk, data.v2_share, data.v3_share, data.v4_share)
        )
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def val_samples(data: PoseDataConfig, seed: int = 0) -> dict:
    from ..sim.scenes import split_scene_ids

    parts = [
        trajectories(sid, data, 4, 5000 + seed + i) for i, sid in enumerate(split_scene_ids("val")[: data.val_scenes])
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _warped(prev: np.ndarray, sensed: np.ndarray, res: float) -> np.ndarray:
    from mapping.pose_estimator import warp_previous

    return np.stack([warp_previous(p, tuple(s), res) for p, s in zip(prev, sensed)])


def inputs(model, prev: np.ndarray, cur: np.ndarray, sensed: np.ndarray) -> np.ndarray:
    """The estimator's (B, 4, V, V) inputs: the current patches and the previous ones warped by the sensed
    motion."""
    return np.concatenate([cur, _warped(prev, sensed, model.config.resolution_m)], 1).astype(np.float32)


def evaluate(model, val: dict) -> dict:
    """RMSE of the corrected residual (estimator) and of the raw one (zero), cm, cm, deg."""
    import torch

    model.eval()
    scale = np.array(model.config.target_scale)
    preds = []
    with torch.no_grad():
        for s in range(0, len(val["target"]), 256):
            x = inputs(model, val["prev"][s : s + 256], val["cur"][s : s + 256], val["sensed"][s : s + 256])
            preds.append(model(torch.from_numpy(x)).numpy() * scale)
    pred = np.concatenate(preds)
    t = val["target"].astype(np.float64)
    units = np.array([100.0, 100.0, 180 / math.pi])
    est = np.sqrt(((pred - t) ** 2).mean(0)) * units
    raw = np.sqrt((t**2).mean(0)) * units
    return {
        "rmse_forward_cm": float(est[0]),
        "rmse_left_cm": float(est[1]),
        "rmse_yaw_deg": float(est[2]),
        "raw_forward_cm": float(raw[0]),
        "raw_left_cm": float(raw[1]),
        "raw_yaw_deg": float(raw[2]),
    }


def train(
    cfg: PoseTrainConfig,
    data: PoseDataConfig,
    out: Path,
    resume: bool = False,
    show_progress: bool = True,
    command=None,
) -> dict:
    """Run (or continue) a pose-estimator training run in ``out`` (``training.mapper.supervised_run``)."""
    import torch

    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig
    from perception.checkpoints import CheckpointError

    from .mapper import supervised_run

    try:
        cfg = cfg.check()
        data = data.check()
        if data.patches == "learned":
            cam = _mapper(data.mapper_checkpoint).config.camera
            if (cam.width_px, cam.height_px, cam.hfov_deg, cam.height_m, cam.pitch_deg) != (112, 112, 90.0, 1.25, 0.0):
                raise ValueError(
                    f"--mapper-checkpoint was trained for another camera ({cam}); the trajectories use the default one"
                )
    except (ValueError, CheckpointError) as e:
        raise UserError(str(e)) from None
    scale = torch.tensor(PoseEstimatorConfig().target_scale, dtype=torch.float32)

    def build():
        model = PoseEstimator(PoseEstimatorConfig()).to(cfg.device)
        return model, torch.optim.Adam(model.parameters(), lr=cfg.lr)

    def make_batch(chunk, step):
        rng = np.random.default_rng(np.random.SeedSequence([0xBA9, cfg.seed, step]))
        idx = rng.integers(0, len(chunk["target"]), cfg.batch_size)
        res = PoseEstimatorConfig().resolution_m
        x = np.concatenate([chunk["cur"][idx], _warped(chunk["prev"][idx], chunk["sensed"][idx], res)], 1)
        return {"x": torch.from_numpy(x.astype(np.float32)), "y": torch.from_numpy(chunk["target"][idx]) / scale}

    return supervised_run(
        cfg,
        data,
        out,
        "pose",
        build,
        lambda: val_samples(data, cfg.seed),
        _chunk_job,
        make_batch,
        lambda model, batch: (((model(batch["x"]) - batch["y"]) ** 2).mean(), {}),
        evaluate,
        0xD1,
        "samples",
        "pose estimator",
        resume,
        show_progress,
        command,
    )
