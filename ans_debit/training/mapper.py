"""``ans-debit train mapper`` and ``ans-debit eval mapper``: the depth-free mapper's data, run directory,
resume, held-out evaluation and metrics (``mapping.learned`` holds the models).

Data. Chunk c holds the views (``ans_debit.training.pairs.render_pool``: views along shortest paths, half of them
looking towards the path's goal, the rest anywhere, as the exploring agent looks) of ``scenes_per_chunk``
training apartments drawn from (seed, c), each frame with its depth image and its label: the depth
projection (``mapping.projection``, the ``--mapper depth`` patch). Worker processes render the next
chunks while the model trains; batches mix the ``mix_chunks`` most recent chunks, and batch k is drawn
with (seed, k) and runs its dropout with a generator seeded by (seed, k), so a resumed run repeats an
uninterrupted one exactly.

Run directory (``--out``): ``config.json``, ``log.csv`` (loss, learning rate, frames/s, the share of time
waiting for data), ``eval.csv`` (held-out per-frame figures every ``eval_every`` steps on fixed frames of
the first ``val_scenes`` val apartments), ``state.safetensors`` (+ ``.json``), ``model.safetensors`` +
``model.json`` (the final model, its config and card data), ``commands.txt``, ``loss.png``.

Metrics (``frame_metrics``): for each channel (obstacle, explored, and free = explored and not obstacle),
the per-frame IoU |P & T| / |P | T| and F1 2 |P & T| / (|P| + |T|), averaged over the frames whose union is
not empty, and ``miou`` = mean of the free and obstacle IoU (IndoLayout's mIoU).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..base.errors import UserError
from .mapper_data import MapperDataConfig, _chunk_job, frame_metrics, predict_frames, val_frames


@dataclass(frozen=True)
class MapperTrainConfig:
    design: str = "depth"
    width: int = 32
    input_px: int = 128
    fc_dim: int = 1024
    bev_channels: int = 16
    loss: str = "bce"
    """ans, bev: bce or focal (``mapping.learned.patch_loss``)."""
    obstacle_weight: float = 1.0
    """ans, bev: the weight of the obstacle channel's positive cells in the patch loss (walls are thin)."""
    aux_weight: float = 0.0
    """ans, bev: the weight of the second label's obstacle channel (``MapperDataConfig.aux_label``) beside
    the first one's in the obstacle loss: (first + aux_weight * second) / (1 + aux_weight); the explored
    channel learns the first label only."""
    init: str = ""
    """A mapper checkpoint (``mapping.checkpoints.load_mapper``) whose weights the run starts from; its
    design and sizes must be this run's."""
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    min_lr: float = 1e-5
    warmup_steps: int = 100
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    eval_every: int = 250
    ckpt_every: int = 50
    device: str = "cpu"
    threads: int = 1

    def check(self) -> MapperTrainConfig:
        from mapping.learned import DESIGNS, LOSSES

        if self.design not in DESIGNS:
            raise ValueError(f"--design '{self.design}' is not one of {', '.join(DESIGNS)}")
        if self.loss not in LOSSES:
            raise ValueError(f"--loss '{self.loss}' is not one of {', '.join(LOSSES)}")
        if not self.obstacle_weight > 0:
            raise ValueError("--obstacle-weight must be positive")
        if not self.aux_weight >= 0:
            raise ValueError("--aux-weight must be at least 0")
        if self.aux_weight > 0 and self.design not in ("ans", "bev"):
            raise ValueError(f"--aux-weight: the {self.design} design learns depth, not a patch label")
        for name in ("steps", "batch_size", "eval_every", "ckpt_every", "width"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1")
        if not (self.lr > 0 and 0 <= self.min_lr <= self.lr):
            raise ValueError("--lr must be positive and --min-lr in [0, --lr]")
        if self.input_px % 32 or self.input_px < 64:
            raise ValueError(f"--input-px {self.input_px} must be a multiple of 32, at least 64")
        return self


# ------------------------------------------------------------------------------------------ a run
def get_lr(step: int, cfg: MapperTrainConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1 + math.cos(math.pi * min(1.0, t)))


def model_config(cfg: MapperTrainConfig, data: MapperDataConfig):
    from mapping.learned import CameraSpec, LearnedMapperConfig

    cam = data.camera
    return LearnedMapperConfig(
        design=cfg.design,
        width=cfg.width,
        input_px=cfg.input_px,
        fc_dim=cfg.fc_dim,
        bev_channels=cfg.bev_channels,
        camera=CameraSpec(
            width_px=cam["width_px"],
            height_px=cam["height_px"],
            hfov_deg=cam["hfov_deg"],
            height_m=cam["height_m"],
            pitch_deg=cam["pitch_deg"],
        ),
    )


def make_batch(chunk: dict, step: int, seed: int, batch_size: int, aux_label: str = "") -> dict:
    import torch

    rng = np.random.default_rng(np.random.SeedSequence([0xBA8, seed, step]))
    idx = rng.integers(0, len(chunk["rgb"]), batch_size)
    batch = {
        "rgb": torch.from_numpy(chunk["rgb"][idx]),
        "depth": torch.from_numpy(chunk["depth"][idx].astype(np.float32)),
        "ego": torch.from_numpy(chunk["ego"][idx]),
    }
    if aux_label:
        batch["ego_aux"] = torch.from_numpy(chunk[f"ego_{aux_label}"][idx])
    return batch


def _supervised_step(model, opt, batch: dict, loss_fn, cfg, salt: int, step: int) -> tuple[dict, float]:
    """One AdamW step on the clipped gradient of ``loss_fn``, its dropout seeded by (``salt``, seed, step):
    the log row's figures and the loss."""
    import torch

    model.train()
    torch.manual_seed(int(np.random.SeedSequence([salt, cfg.seed, step]).generate_state(1)[0]))
    for g in opt.param_groups:
        g["lr"] = get_lr(step, cfg)
    loss, parts = loss_fn(model, batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    gn = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
    opt.step()
    loss_value = float(loss.detach())
    figures = {
        "loss": round(loss_value, 6),
        **{k: round(v, 6) for k, v in parts.items()},
        "grad_norm": round(float(gn), 6),
        "lr": get_lr(step, cfg),
    }
    return figures, loss_value


def supervised_run(
    cfg,
    data,
    out: Path,
    task: str,
    build,
    make_val,
    job,
    make_batch,
    loss_fn,
    evaluate,
    salt: int,
    rate_name: str,
    title: str,
    resume: bool = False,
    show_progress: bool = True,
    command: str | None = None,
    init: dict | None = None,
) -> dict:
    """The step that ``train mapper`` and ``train pose`` share (checked ``cfg``, the data config ``data``), in
    the trainers' common run (``training.scaffold``): the model and optimiser from ``build()`` after seeding
    torch, the chunks of ``job``, batch k from ``make_batch(chunk, k)`` with its dropout seeded by (``salt``,
    seed, k), ``loss_fn(model, batch) -> (loss, parts)``, AdamW's step on the clipped gradient,
    ``evaluate(model, val)`` on ``make_val()``, and the final model (``mapping.checkpoints.save_model`` with
    kind ``task``) and curves. ``init``: the record of the checkpoint the run starts from (``init_record``)."""
    import torch

    from mapping.checkpoints import save_model
    from viz.figures import training_curves

    from .lineage import resume_difference
    from .scaffold import TrainingRun, hardware, run_steps

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out)
    doc = {"train": {"task": task, **asdict(cfg)}, "data": asdict(data)}
    with TrainingRun(out, doc, resume, command, resume_difference, init) as run:
        torch.manual_seed(cfg.seed)
        model, opt = build()
        step = run.restore(model, opt)
        val = make_val()

        def one_step(chunk, step):
            batch = {k: v.to(cfg.device) for k, v in make_batch(chunk, step).items()}
            return _supervised_step(model, opt, batch, loss_fn, cfg, salt, step)

        step, result, extra = run_steps(
            run,
            cfg,
            data,
            task,
            job,
            one_step,
            lambda: evaluate(model, val),
            model,
            opt,
            step,
            merge=lambda recent: {k: np.concatenate([c[k] for c in recent]) for k in recent[0]},
            rate_name=rate_name,
            per_step=cfg.batch_size,
            desc=f"train {title}",
            bar_disable=not show_progress,
        )
        meta = {
            "train": doc["train"],
            "data": doc["data"],
            "steps": step,
            f"{rate_name}_seen": step * cfg.batch_size,
            **extra(),
            "hardware": hardware(cfg.device),
            "final_eval": result,
        }
        save_model(model, task, out / "model.safetensors", meta)
        training_curves(out / "loss.png", out / "log.csv", out / "eval.csv", title)
        return result


def train(
    cfg: MapperTrainConfig,
    data: MapperDataConfig,
    out: Path,
    resume: bool = False,
    show_progress: bool = True,
    command: str | None = None,
) -> dict:
    """Run (or continue) a mapper training run in ``out``; returns the final held-out figures."""
    import torch

    from mapping.learned import LearnedMapper, mapper_loss

    try:
        cfg = cfg.check()
        data = data.check()
        mcfg = model_config(cfg, data).check()
    except ValueError as e:
        raise UserError(str(e)) from None
    if cfg.aux_weight > 0 and not data.aux_label:
        raise UserError("--aux-weight needs --aux-label (the second label the obstacle channel learns)")

    start = initial_weights(cfg.init, mcfg) if cfg.init else None

    def build():
        model = LearnedMapper(mcfg).to(cfg.device)
        if start is not None:
            model.load_state_dict(start)
        return model, torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    def evaluate(model, val) -> dict:
        pred = predict_frames(model, val["rgb"])
        m = {k: v for k, v in frame_metrics(pred, val["ego"]).items() if k != "frames"}
        if data.aux_label:
            aux = frame_metrics(pred, val[f"ego_{data.aux_label}"])
            m.update({f"aux_{k}": v for k, v in aux.items() if k != "frames"})
        return m

    return supervised_run(
        cfg,
        data,
        out,
        "mapper",
        build,
        lambda: val_frames(data, cfg.seed, extra_labels=data.extra_labels),
        _chunk_job,
        lambda chunk, step: make_batch(chunk, step, cfg.seed, cfg.batch_size, data.aux_label),
        lambda model, batch: mapper_loss(
            model, model(model.preprocess(batch["rgb"])), batch, cfg.loss, cfg.obstacle_weight, cfg.aux_weight
        ),
        evaluate,
        0xD0,
        "frames",
        f"mapper ({cfg.design})",
        resume,
        show_progress,
        command,
        init_record(cfg.init) if cfg.init else None,
    )


def init_record(init: str) -> dict:
    """The mapper checkpoint a run starts from, as it was when the run began (the file may be replaced
    later, by this run's own export among others): its path, sha256 and the card it carried."""
    from .lineage import _sidecar
    from .lineage import init_record as record

    rec = record(init)
    card = _sidecar(init).get("card")
    return {**rec, "card": card if isinstance(card, dict) else None}


def initial_weights(path: str, mcfg) -> dict:
    """The state dict of the mapper checkpoint ``path`` (``--init``), checked to be of the run's model
    config ``mcfg`` (design, sizes, camera); float32 whatever the checkpoint stores."""
    from dataclasses import asdict as as_dict

    from mapping.checkpoints import load_mapper
    from perception.checkpoints import CheckpointError

    from ..base.configtools import first_difference

    if not Path(path).is_file():
        raise UserError(f"--init '{path}' is not a file; give a mapper checkpoint (.safetensors)")
    try:
        model = load_mapper(path)
    except CheckpointError as e:
        raise UserError(f"--init: {e}") from None
    d = first_difference(as_dict(model.config), as_dict(mcfg))
    if d is not None:
        raise UserError(
            f"--init '{path}' is a mapper with {d[0]} {json.dumps(d[1])}, this run's is {json.dumps(d[2])}; "
            "give the run the checkpoint's design and sizes"
        )
    return {k: v.float() for k, v in model.state_dict().items()}


def default_out() -> Path:
    return Path("runs") / time.strftime("train-mapper-%Y%m%d-%H%M%S")


# ------------------------------------------------------------------------------------------- export
def command_of(doc: dict, out: str) -> str:
    """The ``ans-debit train mapper|pose`` command that makes a run with the config ``doc``, every setting
    spelled out (the flags are the config fields' names; the pose trainer's noise model is ``--noise``)."""
    t, d = doc["train"], doc["data"]
    argv = ["ans-debit", "train", t["task"]]
    for k, v in t.items():
        if k != "task" and v != "":
            argv += [f"--{k.replace('_', '-')}", str(v)]
    for k, v in d.items():
        if k not in ("camera", "prefetch") and v != "":
            argv += ["--noise" if k == "noise_model" else f"--{k.replace('_', '-')}", str(v)]
    return " ".join(argv + ["--out", out])


def _load_run_model(path: Path, task: str):
    from mapping.checkpoints import load_mapper, load_model
    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig

    if task == "pose":
        return load_model(path, "pose", PoseEstimatorConfig, PoseEstimator)
    return load_mapper(path)


def _init_of(run: Path) -> dict | None:
    """The card's record of the checkpoint a run started from (its init.json), or None."""
    try:
        started = json.loads((run / "init.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(started, dict):
        return None
    before = started.get("card") or {}
    return {
        "path": started.get("path"),
        "sha256": started.get("sha256"),
        "command": before.get("command"),
        "steps": before.get("steps"),
        "train_seconds": before.get("train_seconds"),
    }


def _stored_vs_trained(model, back, task: str) -> float:
    """The largest difference between the trained model's outputs and the stored one's on 4 random inputs."""
    import torch

    g = torch.Generator().manual_seed(0)
    if task == "pose":
        V = model.config.vision_range_cells
        x = (torch.rand(4, 4, V, V, generator=g) > 0.7).float()
        with torch.no_grad():
            a, b = model(x), back(x)
    else:
        cam = model.config.camera
        x = torch.randint(0, 256, (4, cam.height_px, cam.width_px, 3), dtype=torch.uint8, generator=g)
        with torch.no_grad():
            a, b = model(model.preprocess(x)), back(back.preprocess(x))
    return float((a - b).abs().max())


def export(run: Path, out: Path, half: bool = False, obstacle_threshold: float | None = None) -> dict:
    """A finished mapper or pose-estimator run's model as a checkpoint to ship (``out`` .safetensors + .json)
    with its card data; the stored model is checked against the trained one on random inputs. A mapper
    carries ``obstacle_threshold`` (None: ``obstacle_level`` of its run, w / (1 + w))."""

    from mapping.checkpoints import save_model
    from perception.checkpoints import CheckpointError

    from ..base.rundir import atomic_write_text, dumps

    run, out = Path(run), Path(out)
    if out.suffix != ".safetensors":
        raise UserError(f"--out '{out}' must end in .safetensors (its .json is written beside it)")
    if out.exists() or out.with_suffix(".json").exists():
        raise UserError(f"'{out}' already exists; choose another --out or remove it first")
    for f in ("config.json", "model.json", "model.safetensors"):
        if not (run / f).is_file():
            raise UserError(f"'{run}' is not a finished training run (no {f}); finish it with --resume")
    doc = json.loads((run / "config.json").read_text())
    task = doc["train"]["task"]
    try:
        model = _load_run_model(run / "model.safetensors", task)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    card = json.loads((run / "model.json").read_text())
    cmds = (run / "commands.txt").read_text().splitlines() if (run / "commands.txt").exists() else []
    meta = {
        "card": {
            "exported_from": str(run.resolve()),
            "command": command_of(doc, str(run)),
            "commands_run": cmds,
            "seed": doc["train"]["seed"],
            "steps": card["steps"],
            "examples_seen": card.get("frames_seen", card.get("samples_seen")),
            "train_seconds": card["train_seconds"],
            "hardware": card["hardware"],
            "final_eval": card["final_eval"],
            "dtype": "float16" if half else "float32",
        }
    }
    init = _init_of(run)
    if init is not None:
        meta["card"]["init"] = init
    if task == "mapper":
        from mapping.checkpoints import obstacle_level

        level = obstacle_level(card, f"run '{run}'") if obstacle_threshold is None else float(obstacle_threshold)
        if not 0.0 < level < 1.0:
            raise UserError(f"--obstacle-threshold {level} must be in (0, 1)")
        meta["obstacle_threshold"] = level
        meta["card"]["obstacle_threshold_from"] = "run" if obstacle_threshold is None else "export"
    out.parent.mkdir(parents=True, exist_ok=True)
    save_model(model, task, out, meta, half=half)
    diff = _stored_vs_trained(model, _load_run_model(out, task), task)
    meta["card"]["stored_vs_trained_max_abs_diff"] = diff
    side = out.with_suffix(".json")
    full = json.loads(side.read_text())
    full.update(meta)
    atomic_write_text(side, dumps(full, indent=2) + "\n")
    return {"out": str(out), "bytes": out.stat().st_size, "dtype": meta["card"]["dtype"], "max_abs_diff": diff}
