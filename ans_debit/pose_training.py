"""``ans-debit train pose``: the odometry-error estimator (``mapping.pose_estimator``) trained on simulated
trajectories.

Data. Trajectory k of chunk c runs in a training apartment drawn from (seed, c): the robot starts on a
random navigable cell and takes ``steps_per_trajectory`` actions (forward with probability 0.6, else a
turn; after a collision it turns), moving under the actuation noise and reading the odometry sensor of
``env.odometry`` (the run's noise model, LoCoBot by default). Each step gives a sample: the egocentric
patches before and after it (the depth projection, the ``--mapper depth`` patch), the sensed motion and the
target, the true motion minus the sensed one. A sample depends only on (seed, chunk, trajectory), so a
resumed run repeats an uninterrupted one. Held-out samples come from the first val apartments.

Run directory as ``train mapper`` (``config.json``, ``log.csv``, ``eval.csv``: RMSE of the residual in
forward and left (cm) and yaw (deg), the estimator's and the zero residual's (raw odometry), ``state``,
``model.safetensors`` + ``.json``, ``commands.txt``, ``loss.png``).
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import Terminated, UserError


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


def trajectories(scene_id: str, data: PoseDataConfig, n: int, seed: int) -> dict:
    """Samples of ``n`` trajectories in one scene (module docstring)."""
    from mapping.pose_correction import relative_motion
    from mapping.projection import MapperConfig, project_depth

    from .sim.camera import CameraConfig
    from .sim.motion import Actuation, MotionConfig, Odometry, OdometryConfig, step
    from .sim.render import Renderer
    from .sim.scenes import load_scene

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
            e = project_depth(r.render(p, cam).depth, cam.hfov_deg, cam.height_m, MapperConfig())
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


def chunk_scenes(seed: int, c: int, n: int) -> list[str]:
    from .sim.scenes import TRAIN_SEED_RANGE

    rng = np.random.default_rng(np.random.SeedSequence([0x5E5, seed, c]))
    return [f"procedural:v1/{int(s)}" for s in rng.choice(TRAIN_SEED_RANGE[1], n, replace=False)]


def _chunk_job(args) -> dict:
    seed, c, data_dict = args
    data = PoseDataConfig(**data_dict)
    parts = [
        trajectories(
            sid, data, data.trajectories_per_scene, int(np.random.SeedSequence([seed, c, k]).generate_state(1)[0])
        )
        for k, sid in enumerate(chunk_scenes(seed, c, data.scenes_per_chunk))
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def val_samples(data: PoseDataConfig, seed: int = 0) -> dict:
    from .sim.scenes import split_scene_ids

    parts = [
        trajectories(sid, data, 4, 5000 + seed + i) for i, sid in enumerate(split_scene_ids("val")[: data.val_scenes])
    ]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def inputs(model, prev: np.ndarray, cur: np.ndarray, sensed: np.ndarray) -> np.ndarray:
    from mapping.pose_estimator import warp_previous

    res = model.config.resolution_m
    warped = np.stack([warp_previous(p, tuple(s), res) for p, s in zip(prev, sensed)])
    return np.concatenate([cur, warped], 1).astype(np.float32)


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
    import torch
    from tqdm import tqdm

    from mapping.checkpoints import save_model
    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig
    from perception.train import load_state, save_state
    from viz.figures import training_curves

    from .configtools import first_difference
    from .mapper_training import get_lr
    from .rundir import RunLock, atomic_write_text, dumps
    from .training import _append_csv, _truncate_csv, hardware

    try:
        cfg = cfg.check()
    except ValueError as e:
        raise UserError(str(e)) from None
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out)
    doc = {"train": {"task": "pose", **asdict(cfg)}, "data": asdict(data)}
    cfg_path, state_path = out / "config.json", out / "state.safetensors"
    if out.exists() and any(p.name != ".lock" for p in out.iterdir()) and not resume:
        raise UserError(f"training directory '{out}' already exists; pass --resume or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    with RunLock(out):
        if cfg_path.exists():
            d = first_difference(json.loads(cfg_path.read_text()), json.loads(dumps(doc)))
            if d is not None:
                raise UserError(
                    f"--resume: '{cfg_path}' was made with other settings: {d[0]} is {json.dumps(d[1])} there, "
                    f"{json.dumps(d[2])} now"
                )
        else:
            atomic_write_text(cfg_path, dumps(doc, indent=2) + "\n")
        if command:
            with open(out / "commands.txt", "a") as fh:
                fh.write(command + "\n")
        torch.manual_seed(cfg.seed)
        model = PoseEstimator(PoseEstimatorConfig()).to(cfg.device)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        step, seconds_before = 0, 0.0
        if resume and state_path.exists():
            meta = load_state(state_path, model, opt)
            step, seconds_before = int(meta["step"]), float(meta.get("train_seconds", 0.0))
            _truncate_csv(out / "log.csv", step)
            _truncate_csv(out / "eval.csv", step)
        val = val_samples(data, cfg.seed)
        from .mapper_training import FrameStream

        first = max(0, step // data.steps_per_chunk - data.mix_chunks + 1)
        stream = FrameStream(cfg.seed, data, first_chunk=first, job=_chunk_job)
        recent: deque = deque(maxlen=data.mix_chunks)
        loaded, chunk, chunk_id = first - 1, None, None
        scale = torch.tensor(model.config.target_scale, dtype=torch.float32)
        bar = tqdm(total=cfg.steps, initial=step, desc="train pose", unit="step", disable=not show_progress)
        t_last, n_since, wait_before = time.perf_counter(), 0, 0.0
        t_start = t_last

        def extra() -> dict:
            return {"train_seconds": round(seconds_before + time.perf_counter() - t_start, 2)}

        result: dict = {}
        try:
            while step < cfg.steps:
                if chunk_id != step // data.steps_per_chunk:
                    chunk_id = step // data.steps_per_chunk
                    while loaded < chunk_id:
                        recent.append(stream.get())
                        loaded += 1
                    chunk = {k: np.concatenate([c[k] for c in recent]) for k in recent[0]}
                rng = np.random.default_rng(np.random.SeedSequence([0xBA9, cfg.seed, step]))
                idx = rng.integers(0, len(chunk["target"]), cfg.batch_size)
                x = torch.from_numpy(inputs(model, chunk["prev"][idx], chunk["cur"][idx], chunk["sensed"][idx]))
                y = torch.from_numpy(chunk["target"][idx]) / scale
                model.train()
                torch.manual_seed(int(np.random.SeedSequence([0xD1, cfg.seed, step]).generate_state(1)[0]))
                for g in opt.param_groups:
                    g["lr"] = get_lr(step, cfg)
                loss = ((model(x.to(cfg.device)) - y.to(cfg.device)) ** 2).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                gn = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()
                step += 1
                n_since += cfg.batch_size
                loss_value = float(loss.detach())
                bar.update(1)
                bar.set_postfix(loss=f"{loss_value:.4f}")
                if step % 10 == 0 or step == cfg.steps:
                    now = time.perf_counter()
                    waited = stream.waited_s - wait_before
                    _append_csv(
                        out / "log.csv",
                        {
                            "step": step,
                            "loss": round(loss_value, 6),
                            "grad_norm": round(float(gn), 6),
                            "lr": get_lr(step - 1, cfg),
                            "samples_per_s": round(n_since / (now - t_last), 2),
                            "wait_fraction": round(waited / (now - t_last), 4),
                        },
                    )
                    t_last, n_since, wait_before = now, 0, stream.waited_s
                if step % cfg.eval_every == 0 or step == cfg.steps:
                    result = {"step": step, **evaluate(model, val)}
                    _append_csv(out / "eval.csv", result)
                if step % cfg.ckpt_every == 0 or step == cfg.steps:
                    save_state(state_path, model, opt, step, extra())
        except (KeyboardInterrupt, Terminated):
            save_state(state_path, model, opt, step, extra())
            raise
        finally:
            stream.close()
            bar.close()
        meta = {
            "train": doc["train"],
            "data": doc["data"],
            "steps": step,
            "samples_seen": step * cfg.batch_size,
            **extra(),
            "hardware": hardware(cfg.device),
            "final_eval": result,
        }
        save_model(model, "pose", out / "model.safetensors", meta)
        training_curves(out / "loss.png", out / "log.csv", out / "eval.csv", "pose estimator")
        return result
