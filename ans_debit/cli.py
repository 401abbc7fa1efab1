"""The ``ans-debit`` command line. User mistakes print one line (``ans-debit: error: ...``) and exit 2."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .runner import UserError


def _scene_arg(args):
    from .sim.meshio import SceneLoadError
    from .sim.scenes import load_scene

    start = None
    if args.start:
        try:
            start = tuple(float(v) for v in args.start.split(","))
            assert len(start) == 3
        except (ValueError, AssertionError):
            raise UserError(
                f"--start must be three comma-separated numbers x,y,z (world metres), not '{args.start}'"
            ) from None
    try:
        return load_scene(args.scene, up=args.up, scale=args.scale, start=start)
    except SceneLoadError as e:
        raise UserError(str(e)) from None


def _check_out(path: str) -> Path:
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise UserError(f"output folder '{parent}' does not exist; create it or choose another path")
    if p.is_dir():
        raise UserError(f"output '{p}' is a directory; give a file name")
    return p


# ---------------------------------------------------------------------------------------------- run
def _run_config(args):
    from .runner import RunConfig

    if args.episodes_file and not Path(args.episodes_file).is_file():
        raise UserError(f"episode file '{args.episodes_file}' does not exist")
    return RunConfig(
        agent=args.agent,
        task=args.task,
        split=None if args.episodes_file else args.split,
        episodes_file=args.episodes_file,
        num_episodes=args.episodes,
        seed=args.seed,
        max_steps=args.max_steps,
        odometry_noise=args.odometry_noise,
        scenes_dir=args.scenes_dir,
        up=args.up,
        threshold=getattr(args, "threshold", 0.5),
        mapper=args.mapper,
        pose=args.pose,
        perception=args.perception,
        perception_noise=args.perception_noise,
    )


def cmd_run(args) -> int:
    from .runner import run_episodes, validate

    cfg = _run_config(args)
    validate(cfg)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("run-%Y%m%d-%H%M%S")
    recorder = None
    if args.rrd or args.spawn:
        from viz.recorder import RerunRecorder

        if args.workers > 1:
            raise UserError("a rerun recording (--rrd/--spawn) is made by one process; use --workers 1 with it")
        if args.rrd:
            try:
                Path(args.rrd).resolve().parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise UserError(f"cannot create the folder of --rrd '{args.rrd}': {e.strerror}") from None
        recorder = RerunRecorder(args.rrd, spawn=args.spawn)
    try:
        summary = run_episodes(
            cfg, out, workers=args.workers, resume=args.resume, recorder=recorder, show_progress=not args.json
        )
    except KeyboardInterrupt:
        print(f"ans-debit: interrupted; the summary of the finished episodes is in {out}", file=sys.stderr)
        return 130
    finally:
        if recorder is not None:
            recorder.close()
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "config"}))
    else:
        print(
            f"{summary['episodes']} episodes: SR {summary['success_rate']:.3f}  SPL {summary['spl']:.3f}  "
            f"soft-SPL {summary['soft_spl']:.3f}  DTG {summary['distance_to_goal']:.2f} m  -> {out}"
        )
    return 0


def cmd_sweep(args) -> int:
    from .runner import parse_thresholds, run_sweep, validate

    ts = parse_thresholds(args.thresholds)
    cfg = _run_config(args)
    validate(cfg)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("sweep-%Y%m%d-%H%M%S")
    try:
        rows = run_sweep(cfg, ts, out, workers=args.workers, resume=args.resume, show_progress=not args.json)
    except KeyboardInterrupt:
        print(f"ans-debit: interrupted; finished thresholds are in {out} (continue with --resume)", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(rows))
    else:
        print((out / "sweep.md").read_text())
    return 0


# ---------------------------------------------------------------------------------------------- sim
def cmd_sim_view(args) -> int:
    import numpy as np

    from mapping.frames import Pose2D
    from viz.figures import scene_overview

    from .sim.render import CameraConfig, Renderer

    out = _check_out(args.out)
    scene = _scene_arg(args)
    grid = scene.navgrid
    rng = np.random.default_rng(args.seed)
    r = Renderer(scene)
    cam = CameraConfig(width_px=args.size, height_px=args.size)
    # spread the views over rooms when the scene has them
    pts = []
    if scene.rooms:
        order = rng.permutation(len(scene.rooms))
        for k in order[: args.views]:
            x0, z0, x1, z1 = scene.rooms[k].rect
            rr, cc = np.nonzero(grid.navigable)
            xs, zs = grid.spec.cell_to_world(rr, cc)
            m = (xs > x0) & (xs < x1) & (zs > z0) & (zs < z1)
            if m.any():
                j = rng.choice(np.nonzero(m)[0])
                pts.append((xs[j], zs[j]))
    while len(pts) < args.views:
        pts.append(tuple(grid.sample_navigable(rng, 1)[0]))
    poses = []
    for x, z in pts:  # look towards the farthest open direction
        best = max(
            np.linspace(-np.pi, np.pi, 12, endpoint=False),
            key=lambda a: float(np.median(r.render(Pose2D(x, z, a), CameraConfig(width_px=16, height_px=16)).depth)),
        )
        poses.append(Pose2D(float(x), float(z), float(best)))
    frames = [r.render(p, cam) for p in poses]
    s = grid.spec
    extent = (s.origin_x, s.origin_x + s.cols * s.resolution_m, s.origin_z + s.rows * s.resolution_m, s.origin_z)
    rooms = [(f"{rm.kind}", rm.rect) for rm in scene.rooms]
    title = (
        f"{scene.scene_id}: {len(scene.rooms) or '-'} rooms, {grid.navigable_area_m2:.1f} m^2 navigable, "
        f"{len(scene.triangles)} triangles, {len(scene.objects)} objects"
    )
    scene_overview(
        out,
        title,
        [f.rgb for f in frames],
        poses,
        grid.navigable,
        grid.obstacle,
        extent,
        rooms,
        depths=[f.depth for f in frames] if args.depth else None,
    )
    print(f"wrote {out}")
    return 0


def cmd_bench_planner(args) -> int:
    from .bench import bench_planner

    res = bench_planner(repeats=args.repeats)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_agent(args) -> int:
    from .bench import bench_agent

    res = bench_agent(episodes=args.episodes, max_steps=args.max_steps)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_sim(args) -> int:
    from .bench import bench_sim

    res = bench_sim(args.scene, seconds=args.seconds, width=args.size, batch=args.batch)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


# ----------------------------------------------------------------------------------------- episodes
def cmd_episodes_generate(args) -> int:
    from .sim.episodes import EpisodeGenConfig, generate_episodes, generate_instance_episodes, write_episodes
    from .sim.render import Renderer

    out = _check_out(args.out)
    if args.n < 1:
        raise UserError(f"--n must be at least 1, not {args.n}")
    scene = _scene_arg(args)
    bins = tuple(b.strip() for b in args.bins.split(",") if b.strip())
    gen = generate_instance_episodes if args.task == "instance_imagenav" else generate_episodes
    try:
        eps = gen(scene, args.n, args.seed, EpisodeGenConfig(bins=bins), renderer=Renderer(scene))
    except ValueError as e:
        raise UserError(str(e)) from None
    write_episodes(eps, out)
    print(f"wrote {len(eps)} episodes to {out}")
    return 0


def cmd_episodes_make_split(args) -> int:
    """The committed command that makes the shipped episode sets (one scene after another)."""
    from tqdm import tqdm

    from .sim.episodes import EpisodeGenConfig, generate_episodes, generate_instance_episodes, write_episodes
    from .sim.render import Renderer
    from .sim.scenes import load_scene, split_scene_ids

    out = _check_out(args.out)
    ids = split_scene_ids(args.split)[: args.scenes]
    bins = tuple(b.strip() for b in args.bins.split(",") if b.strip())
    gen = generate_instance_episodes if args.task == "instance_imagenav" else generate_episodes
    eps = []
    for k, sid in enumerate(tqdm(ids, desc=f"{args.split} scenes")):
        scene = load_scene(sid)
        eps += gen(
            scene,
            args.per_bin * len(bins),
            args.seed + k,
            EpisodeGenConfig(bins=bins),
            renderer=Renderer(scene),
            id_prefix=f"{args.split}-{scene.meta['seed']}-",
        )
    write_episodes(eps, out)
    print(f"wrote {len(eps)} episodes from {len(ids)} scenes to {out}")
    return 0


def cmd_episodes_info(args) -> int:
    from .sim.episodes import EpisodeFileError, episodes_info, read_episodes

    try:
        eps = read_episodes(args.file)
    except EpisodeFileError as e:
        raise UserError(str(e)) from None
    info = episodes_info(eps)
    if args.json:
        print(json.dumps(info))
    else:
        print(
            f"{info['count']} episodes in {info['num_scenes']} scenes; difficulty {info['difficulty']}; "
            f"geodesic {info['geodesic_distance_m']}"
        )
    return 0


# ------------------------------------------------------------------------------------------- parser
def _add_scene_args(p):
    p.add_argument(
        "--scene", required=True, help="procedural:v1/<seed>, or a .glb/.gltf/.obj/.ply mesh, or a ROS map.yaml"
    )
    p.add_argument(
        "--up", choices=("y", "z"), default="y", help="up axis of a mesh file (default y, the glTF convention)"
    )
    p.add_argument("--scale", type=float, default=1.0, help="scale factor for a mesh file (default 1)")
    p.add_argument(
        "--start",
        default=None,
        help="x,y,z world point: use the floor under it and its navigable component (default: the largest)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ans-debit", description="Modular image-goal navigation (ANS + DEBiT) on an embedded simulator."
    )
    sub = p.add_subparsers(dest="command", required=True)

    def add_run_args(r, threshold: bool = True):
        r.add_argument("--episodes", type=int, default=None, help="number of episodes (default: the whole set)")
        r.add_argument("--split", default="val", help="val or test (shipped episodes) or train (generated)")
        r.add_argument("--episodes-file", default=None, help="a habitat episode file instead of a split")
        r.add_argument("--task", choices=("imagenav", "instance_imagenav"), default="imagenav")
        r.add_argument(
            "--agent", default="ans", help="ans (the navigator, default) or shortest-path (privileged oracle)"
        )
        if threshold:
            r.add_argument(
                "--threshold", type=float, default=0.5, help="visibility threshold T in [0, 1] (default 0.5)"
            )
        r.add_argument("--mapper", default="depth", help="depth (project the depth sensor) or gt (true map)")
        r.add_argument("--pose", default="odometry", help="odometry (noisy sensor) or gt")
        r.add_argument("--perception", default="oracle", help="oracle (simulator labels)")
        r.add_argument("--perception-noise", type=float, default=0.0, help="noise level of the oracle perception")
        r.add_argument("--out", default=None, help="run directory (default runs/<kind>-<time>)")
        r.add_argument("--workers", type=int, default=1, help="worker processes (results do not depend on it)")
        r.add_argument("--resume", action="store_true", help="continue an existing run directory")
        r.add_argument("--seed", type=int, default=0)
        r.add_argument("--max-steps", type=int, default=1000)
        r.add_argument(
            "--odometry-noise", type=float, default=1.0, help="odometry noise level (0 = none, 1 = LoCoBot-like)"
        )
        r.add_argument("--scenes-dir", default=None, help="where mesh files named by an episode file live")
        r.add_argument("--up", choices=("y", "z"), default="y", help="up axis of mesh scenes named by episodes")
        r.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")

    r = sub.add_parser("run", help="run the navigator over an episode set and write a run directory")
    add_run_args(r)
    r.add_argument("--rrd", default=None, help="save a rerun recording of the run to this .rrd file")
    r.add_argument("--spawn", action="store_true", help="open a rerun viewer and stream the run to it")
    r.set_defaults(func=cmd_run)

    sw = sub.add_parser("sweep", help="threshold sensitivity: one run per T, sweep.csv/md/png")
    sw.add_argument("--thresholds", required=True, help="lo:hi:step (e.g. 0.1:0.9:0.1) or a list (0.2,0.5,0.8)")
    add_run_args(sw, threshold=False)
    sw.set_defaults(func=cmd_sweep)

    s = sub.add_parser("sim", help="the embedded simulator").add_subparsers(dest="sim_command", required=True)
    v = s.add_parser("view", help="a PNG of a scene: agent views and the top-down navigable grid")
    _add_scene_args(v)
    v.add_argument("--out", required=True, help="PNG file to write")
    v.add_argument("--views", type=int, default=8)
    v.add_argument("--size", type=int, default=224, help="view size in pixels")
    v.add_argument("--depth", action="store_true", help="also show the depth of each view")
    v.add_argument("--seed", type=int, default=0)
    v.set_defaults(func=cmd_sim_view)

    b = sub.add_parser("bench", help="performance figures as JSON").add_subparsers(dest="bench_command", required=True)
    bs = b.add_parser("sim", help="rendering frames/s (RGB + depth)")
    bs.add_argument("--scene", default="procedural:v1/10000")
    bs.add_argument("--seconds", type=float, default=3.0)
    bs.add_argument("--size", type=int, default=112)
    bs.add_argument("--batch", type=int, default=8)
    bs.add_argument("--json", action="store_true", help="one line of JSON")
    bs.set_defaults(func=cmd_bench_sim)
    bp = b.add_parser("planner", help="ms per FMM plan, whole map vs window")
    bp.add_argument("--repeats", type=int, default=30)
    bp.add_argument("--json", action="store_true", help="one line of JSON")
    bp.set_defaults(func=cmd_bench_planner)
    ba = b.add_parser("agent", help="navigator steps/s")
    ba.add_argument("--episodes", type=int, default=3)
    ba.add_argument("--max-steps", type=int, default=200)
    ba.add_argument("--json", action="store_true", help="one line of JSON")
    ba.set_defaults(func=cmd_bench_agent)

    e = sub.add_parser("episodes", help="episode sets").add_subparsers(dest="episodes_command", required=True)
    g = e.add_parser("generate", help="generate episodes in one scene")
    _add_scene_args(g)
    g.add_argument("--n", type=int, required=True, help="number of episodes")
    g.add_argument("--seed", type=int, required=True)
    g.add_argument("--out", required=True, help="episode file (.json.gz)")
    g.add_argument(
        "--bins", default="easy,medium,hard", help="difficulty bins, comma-separated (easy, medium, hard, extra)"
    )
    g.add_argument("--task", choices=("imagenav", "instance_imagenav"), default="imagenav")
    g.set_defaults(func=cmd_episodes_generate)
    ms = e.add_parser("make-split", help="the shipped episode set of a split (scenes of the split, per-bin counts)")
    ms.add_argument("--split", choices=("val", "test"), required=True)
    ms.add_argument("--task", choices=("imagenav", "instance_imagenav"), default="imagenav")
    ms.add_argument("--scenes", type=int, default=14)
    ms.add_argument("--per-bin", type=int, default=10)
    ms.add_argument("--bins", default="easy,medium,hard")
    ms.add_argument("--seed", type=int, default=0)
    ms.add_argument("--out", required=True)
    ms.set_defaults(func=cmd_episodes_make_split)
    i = e.add_parser("info", help="count, scenes, difficulty histogram, geodesic statistics")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_episodes_info)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"ans-debit: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ans-debit: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
