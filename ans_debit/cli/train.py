"""``train croco | rpev | mapper | pose | export``: the training commands and their run directories."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..base.errors import Terminated, UserError
from .common import SEED, _choice, _command_line, _number


def train_configs(args):
    """(TrainConfig, DataConfig) of parsed ``train croco|rpev`` arguments."""
    from dataclasses import replace

    from perception.train import TrainConfig

    from ..training.encoder import DataConfig
    from ..training.pairs import PoolConfig

    if args.v2_share + args.v3_share + args.v4_share > 1.0 + 1e-9:
        raise UserError(
            f"--v2-share {args.v2_share}, --v3-share {args.v3_share} and --v4-share {args.v4_share} add up to "
            "more than 1; lower one of them"
        )
    cfg = TrainConfig(
        task=args.train_command,
        variant=args.variant,
        init=args.init,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        min_lr=min(args.min_lr, args.lr),
        head_lr_scale=args.head_lr_scale,
        warmup_steps=args.warmup_steps,
        weight_decay=args.weight_decay,
        grad_clip=args.grad_clip,
        mask_ratio=args.mask_ratio,
        tau=args.tau,
        rpev_head=args.rpev_head,
        covis_weight=args.covis_weight,
        corr_weight=args.corr_weight,
        balance_range=args.balance_range,
        freeze_encoder=args.freeze_encoder,
        seed=args.seed,
        eval_every=args.eval_every,
        ckpt_every=args.ckpt_every,
        snapshot_every=args.snapshot_every,
        patch_embed=args.patch_embed,
        device=args.device,
        threads=args.threads,
    )
    data = replace(
        DataConfig(),
        scenes_per_chunk=args.scenes_per_chunk,
        steps_per_chunk=args.steps_per_chunk,
        mix_chunks=args.mix_chunks,
        balance_v=args.balance_v,
        group_views=args.group_views,
        v2_share=args.v2_share,
        v3_share=args.v3_share,
        v4_share=args.v4_share,
        workers=args.workers,
        val_scenes=args.val_scenes,
        val_pairs=args.val_pairs,
        pool=PoolConfig(goals=args.goals, goal_camera=args.goal_camera),
    )
    return cfg, data


def _run_trainer(train, cfg, data, out: Path, args) -> int:
    """Run a ``train`` command's trainer; Ctrl-C or SIGTERM says where the train state is."""
    from ..base.rundir import dumps

    try:
        res = train(cfg, data, out, resume=args.resume, show_progress=not args.json, command=_command_line(args))
    except (KeyboardInterrupt, Terminated) as e:
        print(f"ans-debit: interrupted; the train state is in {out} (continue with --resume)", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    print(dumps({"out": str(out), **res}))
    return 0


def cmd_train(args) -> int:
    from ..training.encoder import default_out, train

    cfg, data = train_configs(args)
    out = Path(args.out) if args.out else default_out(cfg.task)
    return _run_trainer(train, cfg, data, out, args)


"""Settings added after runs were made, and the value those runs had."""


def command_from_config(doc: dict, out: str) -> str | None:
    """The ``ans-debit train`` command that makes a run with exactly the config ``doc`` (config.json), every
    setting spelled out; None when some setting has no flag (the command would make another run)."""
    import shlex
    from dataclasses import asdict

    from ..base.rundir import dumps
    from ..training.lineage import FLAGS, LEGACY, get_key, without_legacy

    t = doc["train"]
    argv = ["train", t["task"]]
    for flag, key in FLAGS:
        try:
            v = get_key(doc, key)
        except KeyError:
            v = LEGACY[key]
        if v is not None:
            argv += [f"--{flag}", str(v)]
    if t["freeze_encoder"]:
        argv.append("--freeze-encoder")
    argv += ["--out", out]
    from . import build_parser  # the whole parser (it imports this module)

    cfg, data = train_configs(build_parser().parse_args(argv))
    made = json.loads(dumps({"train": asdict(cfg), "data": asdict(data)}))
    made = without_legacy(doc, made)  # settings added later: absent from older configs, which ran as LEGACY says
    if made != json.loads(dumps(doc)):
        return None
    return " ".join(["ans-debit", *(shlex.quote(a) for a in argv)])


def cmd_train_export(args) -> int:
    from ..base.rundir import dumps
    from ..training.lineage import export

    try:
        doc = json.loads((Path(args.run) / "config.json").read_text())
    except (OSError, ValueError):
        doc = None
    from ..training.policy import export as export_policy
    from ..training.policy import is_policy_run

    if is_policy_run(doc):
        if args.half or args.obstacle_threshold is not None:
            raise UserError("--half and --obstacle-threshold are not for a global-policy run; leave them out")
        print(dumps(export_policy(Path(args.run), Path(args.out))))
        return 0
    try:
        task = doc["train"]["task"]
    except (KeyError, TypeError):
        task = None
    if args.obstacle_threshold is not None and task not in (None, "mapper"):
        raise UserError(f"--obstacle-threshold is a mapper's setting; leave it out for this {task} run")
    if task in ("mapper", "pose"):
        from ..training.mapper import export as export_mapper

        print(dumps(export_mapper(Path(args.run), Path(args.out), args.half, args.obstacle_threshold)))
        return 0

    print(dumps(export(Path(args.run), Path(args.out), half=args.half, command_of=command_from_config)))
    return 0


def _add_train(sub) -> None:
    from ..training.pairs import GOAL_CAMERAS

    tr = sub.add_parser("train", help="train the learned parts").add_subparsers(dest="train_command", required=True)
    # rpev's defaults are the recipe of the shipped encoder (docs/training.md); croco ignores the RPEV ones
    recipe = {
        "croco": dict(head_lr_scale=0.1, rpev_head="flat", covis_weight=0.0, corr_weight=0.0, balance_v=0.0),
        "rpev": dict(head_lr_scale=1.0, rpev_head="pooled", covis_weight=1.0, corr_weight=1.0, balance_v=0.5),
    }
    for task, what, lr in (
        ("croco", "CroCo cross-view completion pre-training", 1.5e-4),
        ("rpev", "relative pose and visibility fine-tuning (from --init, or from scratch)", 1e-4),
    ):
        d = recipe[task]
        p = tr.add_parser(task, help=what)
        p.add_argument("--variant", default="debit-n", help="model variant when not starting from --init")
        p.add_argument("--init", default=None, help="start from this checkpoint")
        p.add_argument("--steps", type=_number(int, 1, 10_000_000), default=2000)
        p.add_argument("--batch-size", type=_number(int, 1, 65_536), default=16)
        p.add_argument("--lr", type=_number(float, 0, 1, lo_open=True), default=lr)
        p.add_argument("--min-lr", type=_number(float, 0, 1), default=1e-6)
        p.add_argument(
            "--head-lr-scale",
            type=_number(float, 0, 1e3, lo_open=True),
            default=d["head_lr_scale"],
            help="the RPEV head's learning rate as a fraction of --lr",
        )
        p.add_argument("--warmup-steps", type=_number(int, 0, 10_000_000), default=100)
        p.add_argument("--weight-decay", type=_number(float, 0, 10), default=0.05)
        p.add_argument("--grad-clip", type=_number(float, 0, 1e6, lo_open=True), default=1.0)
        p.add_argument("--mask-ratio", type=_number(float, 0, 1, lo_open=True, hi_open=True), default=0.9)
        p.add_argument("--tau", type=_number(float, 0, 1), default=0.1)
        p.add_argument(
            "--rpev-head",
            choices=("flat", "pooled"),
            default=d["rpev_head"],
            help="RPEV head: flat (3,136 features into one wide layer) or pooled (shared per-patch MLP, pooled, "
            "with per-patch co-visibility logits)",
        )
        p.add_argument(
            "--covis-weight",
            type=_number(float, 0, 1e3),
            default=d["covis_weight"],
            help="weight of the per-patch co-visibility loss (pooled head)",
        )
        p.add_argument(
            "--corr-weight",
            type=_number(float, 0, 1e3),
            default=d["corr_weight"],
            help="weight of the cross-attention correspondence loss (attend to the goal patch you see)",
        )
        p.add_argument(
            "--balance-range",
            type=_number(float, 0, 1),
            default=0.0,
            help="RPEV: weight the pose terms as if this share of the pairs that see the goal were drawn evenly "
            "over bins of true range (0-1, 1-2, 2-3, 3-5, 5+ m); 0: as drawn",
        )
        p.add_argument(
            "--balance-v",
            type=_number(float, 0, 1),
            default=d["balance_v"],
            help="share of each RPEV batch drawn evenly over bins of v* (the rest uniformly)",
        )
        p.add_argument(
            "--group-views",
            type=_number(int, 0, 64),
            default=0,
            help="in-batch pair reuse: batches of groups of this many views of one apartment (even, >= 4), every "
            "ordered pair of a group trained on, each view encoded once; --batch-size then counts views",
        )
        p.add_argument(
            "--patch-embed",
            choices=("linear", "conv"),
            default="linear",
            help="from scratch: the patch embedding, linear (ViT's) or conv (a stem of stride-2 3x3 convolutions)",
        )
        p.add_argument(
            "--snapshot-every",
            type=_number(int, 0, 10_000_000),
            default=0,
            help="also keep the model every this many steps in OUT/snapshots (to score several budgets); 0: never",
        )
        p.add_argument("--freeze-encoder", action="store_true")
        p.add_argument("--seed", type=SEED, default=0)
        p.add_argument("--eval-every", type=_number(int, 1, 10_000_000), default=200)
        p.add_argument("--ckpt-every", type=_number(int, 1, 10_000_000), default=50)
        p.add_argument("--scenes-per-chunk", type=_number(int, 1, 1000), default=4)
        p.add_argument("--steps-per-chunk", type=_number(int, 1, 1_000_000), default=60)
        p.add_argument(
            "--mix-chunks", type=_number(int, 1, 1000), default=4, help="batches mix this many most recent chunks"
        )
        p.add_argument("--goals", type=_number(int, 1, 1000), default=6, help="goal views per training scene")
        p.add_argument(
            "--goal-camera",
            type=_choice("goal camera", GOAL_CAMERAS),
            default="agent",
            help="the training pairs' goal views: agent (ImageNav), object (Instance-ImageNav goals, aimed at "
            "furniture), mixed (either, equal odds: one model for both tasks) or instance (other FOV and height)",
        )
        p.add_argument("--workers", type=_number(int, 0, 64), default=1, help="rendering processes (0: inline)")
        p.add_argument("--val-scenes", type=_number(int, 1, 14), default=4)
        p.add_argument("--val-pairs", type=_number(int, 1, 100_000), default=240)
        p.add_argument(
            "--v2-share",
            type=_number(float, 0, 1),
            default=0.0,
            help="share of training scenes from generator v2 (more layouts, surfaces, clutter, light)",
        )
        p.add_argument(
            "--v3-share",
            type=_number(float, 0, 1),
            default=0.0,
            help="share of training scenes from generator v3 (plain interiors: floor plans, one surface for a "
            "building, untextured); with --v2-share at most 1 in all",
        )
        p.add_argument(
            "--v4-share",
            type=_number(float, 0, 1),
            default=0.0,
            help="share of training scenes from generator v4 (scanned floor plans extruded as ROS maps); with "
            "--v2-share and --v3-share at most 1 in all",
        )
        p.add_argument("--device", default="cpu")
        p.add_argument("--threads", type=_number(int, 0, 256), default=0)
        p.add_argument("--out", default=None, help="run directory (default runs/train-<task>-<time>)")
        p.add_argument("--resume", action="store_true")
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=cmd_train)
    _add_train_mapper(tr)
    _add_train_pose(tr)
    _add_train_policy(tr)
    ex = tr.add_parser("export", help="a finished run's model as a checkpoint to ship, with its card data")
    ex.add_argument("run", help="the run directory (the runs its --init came from are recorded too)")
    ex.add_argument("--out", required=True, help="FILE.safetensors (FILE.json is written beside it)")
    ex.add_argument("--half", action="store_true", help="store float16 weights (half the size)")
    ex.add_argument(
        "--obstacle-threshold",
        type=_number(float, 0, 1, lo_open=True, hi_open=True),
        default=None,
        help="mapper: the obstacle level the checkpoint carries (default w / (1 + w) of its obstacle weight w); "
        "choose it on val frames (ans-debit eval mapper --obstacle-threshold)",
    )
    ex.set_defaults(func=cmd_train_export)


def _optional(parse):
    """``parse``, letting the empty default (none) through: argparse parses a string default too."""

    def parse_or_empty(text: str):
        return text if text == "" else parse(text)

    parse_or_empty.__name__ = parse.__name__
    return parse_or_empty


def _add_train_mapper(tr) -> None:
    from ..training.mapper import MapperTrainConfig
    from ..training.mapper_data import MapperDataConfig

    t, d = MapperTrainConfig(), MapperDataConfig()
    p = tr.add_parser("mapper", help="the depth-free mapper: RGB to the egocentric patch (mapping.learned)")
    p.add_argument(
        "--design",
        choices=("ans", "depth", "bev"),
        default=t.design,
        help="ans (ANS's Neural SLAM mapper: the patch directly), depth (a depth network, then the projection) "
        "or bev (image features carried to the ground plane by the camera geometry, a convolutional head)",
    )
    p.add_argument(
        "--label",
        type=_choice("label", ("depth", "visible", "anticipated")),
        default=d.label,
        help="the patch ans / bev learn: depth (the depth projection), visible (the true occupancy of what the "
        "camera sees) or anticipated (the true occupancy of the whole field of view)",
    )
    p.add_argument("--loss", type=_choice("loss", ("bce", "focal")), default=t.loss, help="ans / bev: the patch loss")
    p.add_argument(
        "--obstacle-weight",
        type=_number(float, 0, 1000, lo_open=True),
        default=t.obstacle_weight,
        help="ans / bev: weight of the obstacle cells in the patch loss",
    )
    p.add_argument(
        "--aux-label",
        type=_optional(_choice("aux-label", ("depth", "visible", "anticipated"))),
        default=d.aux_label,
        help="ans / bev: a second label whose obstacle channel the loss also learns (weight --aux-weight); "
        "the held-out figures are given against it too",
    )
    p.add_argument(
        "--aux-weight",
        type=_number(float, 0, 1000),
        default=t.aux_weight,
        help="ans / bev: the obstacle loss is (label + W * aux label) / (1 + W); explored learns --label only",
    )
    p.add_argument("--init", default=t.init, help="start from this mapper checkpoint (same design and sizes)")
    p.add_argument("--bev-channels", type=_number(int, 1, 512), default=t.bev_channels, help="bev: channels per height")
    p.add_argument("--width", type=_number(int, 4, 512), default=t.width, help="channels of the first encoder stage")
    p.add_argument("--input-px", type=_number(int, 64, 1024), default=t.input_px, help="frames are resized to this")
    p.add_argument("--fc-dim", type=_number(int, 16, 16384), default=t.fc_dim, help="ans: the bottleneck size")
    p.add_argument("--steps", type=_number(int, 1, 10_000_000), default=t.steps)
    p.add_argument("--batch-size", type=_number(int, 1, 65_536), default=t.batch_size)
    p.add_argument("--lr", type=_number(float, 0, 1, lo_open=True), default=t.lr)
    p.add_argument("--min-lr", type=_number(float, 0, 1), default=t.min_lr)
    p.add_argument("--warmup-steps", type=_number(int, 0, 10_000_000), default=t.warmup_steps)
    p.add_argument("--weight-decay", type=_number(float, 0, 10), default=t.weight_decay)
    p.add_argument("--grad-clip", type=_number(float, 0, 1e6, lo_open=True), default=t.grad_clip)
    p.add_argument("--seed", type=SEED, default=t.seed)
    p.add_argument("--eval-every", type=_number(int, 1, 10_000_000), default=t.eval_every)
    p.add_argument("--ckpt-every", type=_number(int, 1, 10_000_000), default=t.ckpt_every)
    p.add_argument("--scenes-per-chunk", type=_number(int, 1, 1000), default=d.scenes_per_chunk)
    p.add_argument("--steps-per-chunk", type=_number(int, 1, 1_000_000), default=d.steps_per_chunk)
    p.add_argument("--mix-chunks", type=_number(int, 1, 1000), default=d.mix_chunks)
    p.add_argument("--goals", type=_number(int, 1, 1000), default=d.goals, help="paths per scene (11 frames each)")
    p.add_argument("--workers", type=_number(int, 0, 64), default=d.workers, help="rendering processes (0: inline)")
    p.add_argument("--val-scenes", type=_number(int, 1, 14), default=d.val_scenes)
    p.add_argument("--val-frames", type=_number(int, 1, 100_000), default=d.val_frames)
    p.add_argument(
        "--v2-share",
        type=_number(float, 0, 1),
        default=d.v2_share,
        help="share of training scenes from generator v2 (more layouts, surfaces, clutter, light); the rest v1",
    )
    p.add_argument(
        "--v3-share",
        type=_number(float, 0, 1),
        default=d.v3_share,
        help="share of training scenes from generator v3 (plain interiors); with --v2-share at most 1 in all",
    )
    p.add_argument(
        "--v4-share",
        type=_number(float, 0, 1),
        default=d.v4_share,
        help="share of training scenes from generator v4 (scanned floor plans extruded as ROS maps); with "
        "--v2-share and --v3-share at most 1 in all",
    )
    p.add_argument(
        "--scenes",
        default=d.scenes,
        help="train on these meshes instead (comma-separated files, --scenes-up, --scenes-scale): labels from "
        "their geometry",
    )
    p.add_argument("--scenes-up", type=_choice("up axis", ("y", "z")), default=d.scenes_up)
    p.add_argument("--scenes-scale", type=_number(float, 0, 1e6, lo_open=True), default=d.scenes_scale)
    p.add_argument(
        "--height-jitter-m",
        type=_number(float, 0, 0.5),
        default=d.height_jitter_m,
        help="training views from a camera up to this much higher or lower",
    )
    p.add_argument(
        "--pitch-jitter-deg", type=_number(float, 0, 30), default=d.pitch_jitter_deg, help="... and tilted this much"
    )
    p.add_argument(
        "--image-noise",
        type=_number(float, 0, 1),
        default=d.image_noise,
        help="probability of each camera degradation (blur, exposure, white balance, noise, JPEG) on training frames",
    )
    p.add_argument("--device", default=t.device)
    p.add_argument("--threads", type=_number(int, 0, 256), default=t.threads)
    p.add_argument("--out", default=None, help="run directory (default runs/train-mapper-<time>)")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train_mapper)


def _add_train_pose(tr) -> None:
    from ..training.pose import PoseDataConfig, PoseTrainConfig

    t, d = PoseTrainConfig(), PoseDataConfig()
    p = tr.add_parser("pose", help="the odometry-error estimator of --pose corrected (mapping.pose_estimator)")
    p.add_argument("--steps", type=_number(int, 1, 10_000_000), default=t.steps)
    p.add_argument("--batch-size", type=_number(int, 1, 65_536), default=t.batch_size)
    p.add_argument("--lr", type=_number(float, 0, 1, lo_open=True), default=t.lr)
    p.add_argument("--min-lr", type=_number(float, 0, 1), default=t.min_lr)
    p.add_argument("--warmup-steps", type=_number(int, 0, 10_000_000), default=t.warmup_steps)
    p.add_argument("--grad-clip", type=_number(float, 0, 1e6, lo_open=True), default=t.grad_clip)
    p.add_argument("--seed", type=SEED, default=t.seed)
    p.add_argument("--eval-every", type=_number(int, 1, 10_000_000), default=t.eval_every)
    p.add_argument("--ckpt-every", type=_number(int, 1, 10_000_000), default=t.ckpt_every)
    p.add_argument("--scenes-per-chunk", type=_number(int, 1, 1000), default=d.scenes_per_chunk)
    p.add_argument("--trajectories-per-scene", type=_number(int, 1, 1000), default=d.trajectories_per_scene)
    p.add_argument("--steps-per-trajectory", type=_number(int, 1, 100_000), default=d.steps_per_trajectory)
    p.add_argument("--steps-per-chunk", type=_number(int, 1, 1_000_000), default=d.steps_per_chunk)
    p.add_argument("--mix-chunks", type=_number(int, 1, 1000), default=d.mix_chunks)
    p.add_argument("--workers", type=_number(int, 0, 64), default=d.workers)
    p.add_argument(
        "--noise", dest="noise_model", type=_choice("noise", ("locobot", "parametric")), default=d.noise_model
    )
    p.add_argument("--noise-level", type=_number(float, 0, 100, lo_open=True), default=d.noise_level)
    p.add_argument("--val-scenes", type=_number(int, 1, 14), default=d.val_scenes)
    p.add_argument(
        "--patches",
        type=_choice("patches", ("depth", "learned")),
        default=d.patches,
        help="the estimator's input patches: depth (the depth projection) or learned (the learned mapper's)",
    )
    p.add_argument(
        "--mapper-checkpoint",
        default=d.mapper_checkpoint,
        help="--patches learned: a mapper (default: the shipped one)",
    )
    p.add_argument(
        "--v2-share", type=_number(float, 0, 1), default=d.v2_share, help="share of training scenes from generator v2"
    )
    p.add_argument(
        "--v3-share", type=_number(float, 0, 1), default=d.v3_share, help="share of training scenes from generator v3"
    )
    p.add_argument(
        "--v4-share", type=_number(float, 0, 1), default=d.v4_share, help="share of training scenes from generator v4"
    )
    p.add_argument("--device", default=t.device)
    p.add_argument("--threads", type=_number(int, 0, 256), default=t.threads)
    p.add_argument("--out", default=None, help="run directory (default runs/train-pose-<time>)")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train_pose)


def cmd_train_pose(args) -> int:
    from dataclasses import fields

    from ..training.pose import PoseDataConfig, PoseTrainConfig, train

    cfg = PoseTrainConfig(**{f.name: getattr(args, f.name) for f in fields(PoseTrainConfig)})
    data = PoseDataConfig(**{f.name: getattr(args, f.name) for f in fields(PoseDataConfig) if f.name != "prefetch"})
    out = Path(args.out) if args.out else Path("runs") / time.strftime("train-pose-%Y%m%d-%H%M%S")
    return _run_trainer(train, cfg, data, out, args)


def cmd_train_mapper(args) -> int:
    from dataclasses import fields

    from ..training.mapper import MapperTrainConfig, default_out, train
    from ..training.mapper_data import MapperDataConfig

    cfg = MapperTrainConfig(**{f.name: getattr(args, f.name) for f in fields(MapperTrainConfig)})
    data = MapperDataConfig(
        **{f.name: getattr(args, f.name) for f in fields(MapperDataConfig) if f.name not in ("camera", "prefetch")}
    )
    out = Path(args.out) if args.out else default_out()
    return _run_trainer(train, cfg, data, out, args)


def _add_train_policy(tr) -> None:
    from ..training.policy import PolicyTrainConfig

    t = PolicyTrainConfig()
    p = tr.add_parser(
        "policy", help="ANS's global policy: PPO on the map-level exploration environment (planning.learned)"
    )
    p.add_argument("--updates", type=_number(int, 1, 10_000_000), default=t.updates, help="PPO updates")
    p.add_argument("--n-envs", type=_number(int, 1, 256), default=t.n_envs, help="episodes per update")
    p.add_argument(
        "--episode-steps", type=_number(int, 25, 100_000), default=t.episode_steps, help="low-level steps an episode"
    )
    p.add_argument("--episodes-per-scene", type=_number(int, 1, 1000), default=t.episodes_per_scene)
    p.add_argument("--v2-share", type=_number(float, 0, 1), default=t.v2_share)
    p.add_argument("--lr", type=_number(float, 0, 1, lo_open=True), default=t.lr)
    p.add_argument("--n-epochs", type=_number(int, 1, 1000), default=t.n_epochs)
    p.add_argument("--batch-size", type=_number(int, 1, 65_536), default=t.batch_size)
    p.add_argument("--gamma", type=_number(float, 0, 1), default=t.gamma)
    p.add_argument("--gae-lambda", type=_number(float, 0, 1), default=t.gae_lambda)
    p.add_argument("--clip-range", type=_number(float, 0, 10, lo_open=True), default=t.clip_range)
    p.add_argument("--ent-coef", type=_number(float, 0, 10), default=t.ent_coef)
    p.add_argument("--vf-coef", type=_number(float, 0, 100), default=t.vf_coef)
    p.add_argument("--max-grad-norm", type=_number(float, 0, 1e6, lo_open=True), default=t.max_grad_norm)
    p.add_argument("--log-std-init", type=_number(float, -10, 10), default=t.log_std_init)
    p.add_argument(
        "--share-extractor",
        action="store_true",
        help="one map encoder for actor and critic (stable-baselines3's default; runs before 2026-12-24 used it)",
    )
    p.add_argument(
        "--feature-norm",
        action=argparse.BooleanOptionalAction,
        default=t.feature_norm,
        help="layer norms in the map encoder (--no-feature-norm: as runs before 2026-12-24)",
    )
    p.add_argument("--eval-every", type=_number(int, 0, 10_000_000), default=t.eval_every)
    p.add_argument("--eval-scenes", type=_number(int, 1, 14), default=t.eval_scenes)
    p.add_argument("--eval-starts", type=_number(int, 1, 100), default=t.eval_starts)
    p.add_argument("--ckpt-every", type=_number(int, 1, 10_000_000), default=t.ckpt_every)
    p.add_argument("--seed", type=SEED, default=t.seed)
    p.add_argument("--threads", type=_number(int, 1, 256), default=t.threads)
    p.add_argument("--init", default=t.init, help="start the actor from this global-policy checkpoint")
    p.add_argument("--out", default=None, help="run directory (default runs/train-policy-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly (--updates may grow)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train_policy)


def cmd_train_policy(args) -> int:
    from dataclasses import fields

    from ..training.policy import PolicyTrainConfig, train

    cfg = PolicyTrainConfig(**{f.name: getattr(args, f.name) for f in fields(PolicyTrainConfig)})
    out = Path(args.out) if args.out else Path("runs") / time.strftime("train-policy-%Y%m%d-%H%M%S")
    return _run_trainer(lambda cfg, _data, out, **kw: train(cfg, out, **kw), cfg, None, out, args)
