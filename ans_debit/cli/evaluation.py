"""``eval scaling | mapper | generalization`` (and the parsers of ``pairs make`` and ``eval rpev``, whose commands
are in ``cli.pairs``): the metrics of the learned parts and the out-of-distribution report."""

from __future__ import annotations

import sys
from pathlib import Path

from ..base.errors import Terminated, UserError
from .common import SEED, _choice, _number
from .pairs import cmd_eval_rpev, cmd_pairs_make


def _mapper_scene_ids(text: str) -> list[str]:
    """``eval mapper --scene-ids``: procedural ids and ranges (procedural:v2/50000-50003) and mesh files."""
    from ..sim.procedural import expand_seed_range

    ids: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            expanded = expand_seed_range(part)
        except ValueError as e:
            raise UserError(f"--scene-ids: {e}") from None
        if expanded is None:
            if not Path(part).is_file():
                raise UserError(f"--scene-ids: '{part}' is neither a procedural id or range nor an existing file")
            ids.append(part)
        else:
            ids += expanded
    if not ids:
        raise UserError("--scene-ids names no scene")
    return ids


def cmd_eval_mapper(args) -> int:
    import time as _time

    from mapping.checkpoints import WEIGHTS, load_mapper, resolve
    from perception.checkpoints import CheckpointError

    from ..base.rundir import atomic_write_text, dumps, file_sha
    from ..sim.meshio import SceneLoadError
    from ..sim.occupancy_labels import LABELS
    from ..training.mapper_data import MapperDataConfig, frame_metrics, predict_frames, val_frames
    from ..training.pairs import PoolError

    try:
        path = resolve(args.checkpoint, WEIGHTS / "mapper.safetensors")
        model = load_mapper(path)
    except CheckpointError as e:
        raise UserError(str(e)) from None
    if args.obstacle_threshold is not None:
        model.obstacle_threshold = args.obstacle_threshold
    cam = model.config.camera
    camera = {"width_px": cam.width_px, "height_px": cam.height_px, "hfov_deg": cam.hfov_deg}
    camera.update(height_m=cam.height_m, pitch_deg=cam.pitch_deg)
    data = MapperDataConfig(
        val_frames=args.frames, camera=camera, label=args.label, scenes_up=args.up, scenes_scale=args.scale
    )
    ids = _mapper_scene_ids(args.scene_ids) if args.scene_ids else None
    t0 = _time.perf_counter()
    try:
        frames = val_frames(data, 0, args.split, args.scenes, extra_labels=LABELS, scene_ids=ids)
    except (SceneLoadError, PoolError) as e:
        raise UserError(str(e)) from None
    pred = predict_frames(model, frames["rgb"])
    res: dict = {"checkpoint": str(path), "sha256": file_sha(path), "design": model.config.design}
    res["obstacle_threshold"] = model.obstacle_threshold
    where = {"scene_ids": ids} if ids else {"split": args.split, "scenes": args.scenes}
    res.update(**where, label=args.label, **frame_metrics(pred, frames["ego"]))
    res.update(_mapper_references(pred, frames, camera, args.label))
    res["seconds"] = round(_time.perf_counter() - t0, 1)
    out = Path(args.out) if args.out else None
    if out is not None:
        _mapper_frames_figure(out, path, pred, frames, args.label, args.split, ids)
    if args.episodes:
        res["episodes"] = _mapper_episodes(args, path, out)
    if out is not None:
        atomic_write_text(out / "eval-mapper.json", dumps(res, indent=2) + "\n")
    print(dumps(res, indent=None if args.json else 2))
    return 0


def _mapper_references(pred, frames: dict, camera: dict, label: str) -> dict:
    """The figures beside the mapper's: the naive reference (every frame gets the per-cell majority patch of
    frames from two train apartments), the mapper against each label, and how far the labels agree with
    each other (one patch cannot score high against two labels that disagree: Jaccard distance is a
    metric, so per frame IoU(P, A) + IoU(P, B) <= 1 + IoU(A, B))."""
    import numpy as np

    from ..sim.occupancy_labels import LABELS
    from ..training.mapper_data import MapperDataConfig, frame_metrics, val_frames

    train = val_frames(MapperDataConfig(val_frames=10**9, camera=camera), 0, "train", 2, extra_labels=LABELS)
    const = {k: (train[f"ego_{k}"].mean(0) > 0.5).astype(np.uint8) for k in LABELS}
    res: dict = {"constant": frame_metrics(np.broadcast_to(const[label], pred.shape), frames["ego"])}
    res["by_label"] = {
        k: {
            **frame_metrics(pred, frames[f"ego_{k}"]),
            "constant": frame_metrics(np.broadcast_to(const[k], pred.shape), frames[f"ego_{k}"]),
        }
        for k in LABELS
    }
    res["label_agreement"] = {
        f"{a}_vs_{b}": frame_metrics(frames[f"ego_{a}"], frames[f"ego_{b}"])
        for i, a in enumerate(LABELS)
        for b in LABELS[i + 1 :]
    }
    return res


def _mapper_frames_figure(out: Path, path: Path, pred, frames: dict, label: str, split: str, ids) -> None:
    """--out: eight of the frames with the mapper's patches beside the labels' (mapper-frames.png)."""
    import numpy as np

    from viz.figures import mapper_figure

    out.mkdir(parents=True, exist_ok=True)
    k = np.linspace(0, len(pred) - 1, 8).astype(int)
    names = {"depth": "depth projection", "visible": "true, visible", "anticipated": "true, anticipated"}
    shown = {names[n]: frames[f"ego_{n}"][k] for n in ("depth", "visible")}
    if label == "anticipated":
        shown[names["anticipated"]] = frames["ego_anticipated"][k]
    title = f"{path.name}, {split if not ids else ', '.join(ids[:3]) + ('...' if len(ids) > 3 else '')}"
    mapper_figure(out / "mapper-frames.png", frames["rgb"][k], pred[k], shown, title)


def _mapper_episodes(args, path: Path, out: Path | None) -> dict:
    """--episodes N: the mapper in the navigator (oracle perception, true pose) on the split's episodes."""
    import time as _time
    from dataclasses import replace

    from ..runs.config import RunConfig, check
    from ..runs.runner import run_episodes

    base = RunConfig()
    cfg = replace(
        base,
        agent=replace(
            base.agent,
            mapper="learned",
            pose="gt",
            perception="oracle",
            learned=replace(base.agent.learned, checkpoint=str(path)),
        ),
        env=replace(base.env, max_steps=args.max_steps),
        episodes=replace(base.episodes, split=args.split, num_episodes=args.episodes),
    )
    run_dir = (out or Path(_time.strftime("runs/eval-mapper-%Y%m%d-%H%M%S"))) / "episodes"
    s = run_episodes(check(cfg), run_dir, show_progress=not args.json)
    return {
        "run": str(run_dir),
        "count": s.get("episodes"),
        "map_obstacle_iou": s.get("map_obstacle_iou"),
        "explored_area_error_m2": s.get("explored_area_error_m2"),
        "explored_area_abs_error_m2": s.get("explored_area_abs_error_m2"),
        "success_rate": s.get("success_rate"),
    }


def cmd_eval_scaling(args) -> int:
    from tqdm import tqdm

    from ..base.rundir import dumps
    from ..training import scaling
    from ..training.pairs import read_pair_set

    runs = {}
    for spec in args.runs:
        label, _, path = spec.rpartition("=")
        run = Path(path)
        if not (run / "config.json").is_file():
            raise UserError(f"'{run}' is not a training run directory (no config.json)")
        if not scaling.snapshots(run):
            raise UserError(f"'{run}' has no snapshots yet; train it with --snapshot-every N")
        runs[label or run.name] = run
    try:
        read_pair_set(args.pairs_dir)
    except ValueError as e:
        raise UserError(str(e)) from None
    total = sum(len(scaling.thin(scaling.snapshots(r), args.points)) for r in runs.values())
    curves, fits = {}, {}
    with tqdm(total=total, desc="snapshots", unit="snapshot", disable=True if args.json else None) as bar:
        for label, run in runs.items():
            curves[label] = scaling.score_run(run, Path(args.pairs_dir), args.tau, bar.update, args.points)
            fits[label] = scaling.trends(curves[label])
    if args.out:
        scaling.scaling_figure(Path(args.out), curves, fits)
    print(dumps({"curves": curves, "trends": fits}, indent=None if args.json else 2))
    return 0


def _add_pair_source(p, default_pairs: int) -> None:
    from ..training.pairs import GOAL_CAMERAS

    p.add_argument(
        "--split",
        type=_choice("split", ("val", "test", "train")),
        default="val",
        help="scenes of a split (default val)",
    )
    p.add_argument("--scenes", default=None, help="comma list of scene ids or files instead of a split")
    p.add_argument("--max-scenes", type=_number(int, 1, 10_000), default=14, help="scenes of the split to use")
    p.add_argument("--pairs", type=_number(int, 1, 10_000_000), default=default_pairs, help="number of pairs")
    p.add_argument("--goals", type=_number(int, 1, 10_000), default=8, help="goal views per scene")
    p.add_argument(
        "--negatives",
        type=_number(int, 0, 10_000_000),
        default=None,
        help="same-apartment negatives besides the pairs (v* = 0, another path's goal; default half of --pairs)",
    )
    p.add_argument(
        "--goal-camera",
        type=_choice("goal camera", GOAL_CAMERAS),
        default="agent",
        help="agent; instance (Instance-ImageNav goal cameras: other FOV and height, anywhere); object "
        "(Instance-ImageNav goals: aimed at a piece of furniture); mixed (agent or object, equal odds)",
    )
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--workers", type=_number(int, 1, 64), default=1, help="rendering processes")
    p.add_argument("--up", type=_choice("up axis", ("y", "z")), default="y", help="up axis of mesh scenes")
    p.add_argument("--scale", type=_number(float, 0, 1e6, lo_open=True), default=1.0, help="scale of mesh scenes")
    p.add_argument("--scenes-dir", default=None)


def _add_pairs_and_eval(sub) -> None:
    pr = sub.add_parser("pairs", help="pair sets for the goal detector").add_subparsers(
        dest="pairs_command", required=True
    )
    mk = pr.add_parser("make", help="render a fixed, reproducible pair set (pairs.npz, pairs.json, pairs.png)")
    _add_pair_source(mk, 1000)
    mk.add_argument("--out", required=True, help="folder to write")
    mk.set_defaults(func=cmd_pairs_make)
    ev = sub.add_parser("eval", help="metrics of the learned parts").add_subparsers(dest="eval_command", required=True)
    er = ev.add_parser("rpev", help="pose and visibility metrics of a goal detector on held-out pairs")
    er.add_argument(
        "--checkpoint",
        default=None,
        help="a DEBiT checkpoint (ours, a training run's directory, a CroCo or DEBiT release); default: shipped",
    )
    er.add_argument(
        "--predictor",
        type=_choice("predictor", ("constant", "oracle", "matching")),
        default=None,
        help="a baseline instead of a checkpoint",
    )
    er.add_argument("--pairs-dir", default=None, help="a pair set made by 'ans-debit pairs make'")
    _add_pair_source(er, 300)
    er.add_argument("--tau", type=_number(float, 0, 1), default=0.1, help="pose metrics over pairs with v* > tau")
    er.add_argument("--out", default=None, help="folder for the figure and the JSON")
    er.add_argument(
        "--range-calibration",
        default=None,
        help="score the checkpoint's predictions mapped through this range calibration (perception.calibration)",
    )
    er.add_argument(
        "--calibration-out",
        default=None,
        help="fit a range calibration of the predictions on these pairs and write it here (fit it on train pairs)",
    )
    er.add_argument(
        "--calibration-min-v",
        type=_number(float, 0, 1),
        default=0.5,
        help="--calibration-out: fit on the pairs whose predicted v is at least this (the navigator's T)",
    )
    er.add_argument(
        "--calibration-per-knot",
        type=_number(int, 5, 100_000),
        default=30,
        help="--calibration-out: pairs per knot (at most 12 knots)",
    )
    er.add_argument(
        "--profile-out",
        default=None,
        help="write the detector's noise profile (JSON) for the oracle: --set agent.oracle.profile=FILE",
    )
    er.add_argument("--json", action="store_true")
    er.set_defaults(func=cmd_eval_rpev)
    es = ev.add_parser(
        "scaling",
        help="score the snapshots of training runs on a pair set: quality against compute, with fitted trends",
    )
    es.add_argument("runs", nargs="+", help="run directories (train rpev --snapshot-every), each LABEL=DIR or DIR")
    es.add_argument("--pairs-dir", required=True, help="a pair set made by 'ans-debit pairs make'")
    es.add_argument("--tau", type=_number(float, 0, 1), default=0.1)
    es.add_argument(
        "--points",
        type=_number(int, 1, 10_000),
        default=None,
        help="score at most this many snapshots a run, spread in log steps (the last always); default all",
    )
    es.add_argument("--out", default=None, help="PNG of the curves (e.g. docs/figures/encoder-scaling.png)")
    es.add_argument("--json", action="store_true")
    es.set_defaults(func=cmd_eval_scaling)
    em = ev.add_parser(
        "mapper", help="per-frame IoU / F1 of a learned mapper on held-out frames, and whole-episode maps"
    )
    em.add_argument("--checkpoint", default=None, help="a learned mapper (file or train run); default: the shipped one")
    em.add_argument("--split", type=_choice("split", ("val", "test")), default="val")
    em.add_argument(
        "--label",
        type=_choice("label", ("depth", "visible", "anticipated")),
        default="depth",
        help="the label of the headline figures and the figure (by_label reports all three)",
    )
    em.add_argument("--scenes", type=_number(int, 1, 1000), default=14, help="apartments the frames come from")
    em.add_argument(
        "--scene-ids",
        default=None,
        help="frames from these scenes instead of --split (comma-separated: procedural:v1/50000-50013, "
        "procedural:v2/..., mesh files with --up and --scale)",
    )
    em.add_argument("--up", type=_choice("up axis", ("y", "z")), default="y", help="up axis of --scene-ids meshes")
    em.add_argument("--scale", type=_number(float, 0, 1e6, lo_open=True), default=1.0, help="their units in metres")
    em.add_argument("--frames", type=_number(int, 1, 1_000_000), default=1000)
    em.add_argument(
        "--obstacle-threshold",
        type=_number(float, 0, 1, True, True),
        default=None,
        help="obstacle level of the patches (default: the checkpoint's own, agent.learned.obstacle_threshold)",
    )
    em.add_argument(
        "--episodes",
        type=_number(int, 0, 100_000),
        default=0,
        help="also run this many episodes (true pose, oracle perception) and score the aggregated maps",
    )
    em.add_argument("--max-steps", type=_number(int, 1, 1_000_000), default=1000, help="step cap of those episodes")
    em.add_argument("--out", default=None, help="folder for the figure, the JSON and the episodes' run")
    em.add_argument("--json", action="store_true")
    em.set_defaults(func=cmd_eval_mapper)
    _add_generalization(ev)
    _add_exploration(ev)


def cmd_eval_generalization(args) -> int:
    from ..base.rundir import dumps
    from ..runs.generalization import parse_arms, parse_scene_sets, run_report
    from .run import _run_config

    sets = parse_scene_sets(args.scenes, up=args.up, scale=args.scale)
    arms = parse_arms(args.arms)
    cfg = _run_config(args)
    out = Path(args.out)
    try:
        report = run_report(
            cfg,
            sets,
            arms,
            out,
            episodes=args.episodes,
            per_bin=args.per_bin,
            per_scene=args.episodes_per_scene,
            seed=args.draw_seed,
            workers=args.workers,
            show_progress=not args.json,
        )
    except (KeyboardInterrupt, Terminated):
        print(f"ans-debit: interrupted; the finished runs are in {out} (the same command continues)", file=sys.stderr)
        raise
    if args.json:
        print(dumps(report))
    else:
        print(f"report: {out / 'report.md'} ({len(report['rows'])} rows), {out / 'report.png'}")
    return 0


def _add_generalization(ev) -> None:
    from ..runs.generalization import ARMS, OOD_SEEDS

    eg = ev.add_parser(
        "generalization",
        help="the default pipeline and its oracle twins side by side on scene sets outside training: one table",
    )
    eg.add_argument(
        "--scenes",
        required=True,
        help=f"comma-separated scene sets: procedural:v1/A-B (ood: {OOD_SEEDS[0]}-{OOD_SEEDS[1]}, in no split), "
        "mesh files (.glb/.gltf/.obj/.ply) and ROS floor plans (.yaml), each file a set",
    )
    eg.add_argument("--out", required=True, help="report folder (the same command again continues it)")
    eg.add_argument(
        "--arms", default=",".join(ARMS), help=f"comma list of {', '.join(ARMS)} (default: all; see report.md)"
    )
    eg.add_argument(
        "--episodes", type=_number(int, 1, 100_000), default=56, help="episodes per set (stratified; at most drawn)"
    )
    eg.add_argument(
        "--per-bin",
        type=_number(int, 1, 1000),
        default=2,
        help="procedural sets: episodes drawn per apartment and difficulty bin",
    )
    eg.add_argument("--episodes-per-scene", type=_number(int, 1, 10_000), default=8, help="mesh / floor plan sets")
    eg.add_argument("--seed", type=SEED, default=None, help="run seed: every episode's randomness (default 0)")
    eg.add_argument("--draw-seed", type=SEED, default=0, help="seed of the episodes' drawing")
    eg.add_argument("--up", type=_choice("up axis", ("y", "z")), default="y", help="up axis of the mesh files")
    eg.add_argument("--scale", type=_number(float, 0, 1e6, lo_open=True), default=1.0, help="mesh units in metres")
    eg.add_argument("--max-steps", type=_number(int, 1, 1_000_000), default=None, help="episode step cap")
    eg.add_argument("--workers", type=_number(int, 1, 256), default=1)
    eg.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field")
    eg.add_argument("--config", default=None, metavar="FILE", help="start from this config")
    eg.add_argument("--json", action="store_true", help="print the report as JSON")
    eg.set_defaults(func=cmd_eval_generalization)


def _scene_list(text: str, up: str, scale: float) -> list[str]:
    from ..runs.generalization import parse_scene_sets

    return [sc for s in parse_scene_sets(text, up=up, scale=scale) for sc in s.scenes]


def cmd_eval_exploration(args) -> int:
    from ..base.rundir import dumps
    from ..training.policy import POLICIES, explore_eval

    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    bad = [p for p in policies if p not in POLICIES]
    if bad or not policies:
        raise UserError(f"--policies: '{args.policies}' is not a comma list of {', '.join(POLICIES)}")
    summary = explore_eval(
        _scene_list(args.scenes, args.up, args.scale),
        policies,
        starts=args.starts,
        seed=args.seed,
        max_steps=args.max_steps,
        checkpoint=args.checkpoint,
        out=Path(args.out) if args.out else None,
        show_progress=not args.json,
        up=args.up,
        scale=args.scale,
    )
    print(dumps(summary))
    return 0


def _add_exploration(ev) -> None:
    ee = ev.add_parser(
        "exploration",
        help="exploration-only episodes in the map-level environment: explored area and coverage of global policies",
    )
    ee.add_argument("--scenes", required=True, help="scene sets, as eval generalization's --scenes")
    ee.add_argument("--policies", default="learned,frontier,random", help="comma list of learned, frontier, random")
    ee.add_argument("--starts", type=_number(int, 1, 1000), default=2, help="seeded starts per scene")
    ee.add_argument("--max-steps", type=_number(int, 25, 100_000), default=1000, help="steps per episode")
    ee.add_argument("--checkpoint", default=None, help="the learned policy (default: the shipped one)")
    ee.add_argument("--seed", type=SEED, default=0)
    ee.add_argument("--up", type=_choice("up axis", ("y", "z")), default="y")
    ee.add_argument("--scale", type=_number(float, 0, 1e6, lo_open=True), default=1.0)
    ee.add_argument("--out", default=None, help="folder for episodes.jsonl, summary.json and coverage.png")
    ee.add_argument("--json", action="store_true", help="no progress bar")
    ee.set_defaults(func=cmd_eval_exploration)
