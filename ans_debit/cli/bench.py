"""``sim view``, the ``bench`` commands (JSON on stdout) and ``check gradients``."""

from __future__ import annotations

import json

from ..base.errors import UserError
from .common import SEED, _add_scene_args, _check_out, _names, _number, _scene_arg


# ---------------------------------------------------------------------------------------------- sim
def cmd_sim_view(args) -> int:
    import numpy as np

    from mapping.frames import Pose2D
    from viz.figures import scene_overview

    from ..sim.render import CameraConfig, Renderer

    out = _check_out(args.out)
    scene = _scene_arg(args)
    grid = scene.navgrid
    rng = np.random.default_rng(args.seed)
    r = Renderer(scene, mipmaps=args.mipmaps)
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
    from ..tools.bench import bench_planner

    res = bench_planner(repeats=args.repeats)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def _batch_sizes(text: str) -> tuple[int, ...]:
    """``--batch-episodes``: a comma list of K >= 1 ("1,4,16"), or "none"."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        ks = tuple(int(k) for k in text.split(",") if k.strip())
    except ValueError:
        ks = ()
    if not ks or min(ks) < 1 or max(ks) > 256:
        raise UserError(f"--batch-episodes '{text}' is not a comma list of sizes 1-256 (e.g. 1,4,16) or none")
    return ks


def cmd_bench_agent(args) -> int:
    from ..tools.bench import bench_agent

    res = bench_agent(
        episodes=args.episodes,
        max_steps=args.max_steps,
        perceptions=tuple(p.strip() for p in args.perception.split(",") if p.strip()),
        variants=tuple(v.strip() for v in args.variants.split(",") if v.strip()),
        batch_episodes=_batch_sizes(args.batch_episodes),
        batch_max_steps=args.batch_max_steps,
    )
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_sweep(args) -> int:
    from ..runs.sweep import parse_thresholds
    from ..tools.bench import bench_sweep

    parse_thresholds(args.thresholds)  # a bad list is a one-line error before anything runs
    res = bench_sweep(
        episodes=args.episodes,
        thresholds=args.thresholds,
        max_steps=args.max_steps,
        split=args.split,
        perception=args.perception,
        independent=args.independent,
    )
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_workers(args) -> int:
    from ..tools.bench_workers import bench_workers

    methods = _names(args.methods)
    bad = [m for m in methods if m not in ("forkserver", "spawn", "fork")]
    if bad or not methods:
        raise UserError(f"--methods: '{args.methods}' is not a comma list of forkserver, spawn, fork")
    res = bench_workers(
        workers=args.workers,
        methods=methods,
        episodes=args.episodes,
        max_steps=args.max_steps,
        mapper=args.mapper,
        pose=args.pose,
        perception=args.perception,
        stall_s=args.stall_s,
        threads=args.threads,
    )
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_explore_env(args) -> int:
    from ..training.policy import bench_env, coverage_check
    from .evaluation import _scene_list

    res = bench_env(args.scene, args.decisions, args.seed)
    if args.check_scenes:
        rows = coverage_check(
            _scene_list(args.check_scenes, "y", 1.0), args.seed, args.check_steps, show_progress=not args.json
        )
        res["coverage_check"] = rows
        res["mean_abs_difference_m2"] = round(sum(abs(r["difference_m2"]) for r in rows) / len(rows), 2)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_recording(args) -> int:
    from ..tools.bench import bench_recording

    res = bench_recording(episodes=args.episodes, max_steps=args.max_steps, split=args.split)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_train(args) -> int:
    from ..tools.bench import bench_train

    try:
        res = bench_train(models=_names(args.models), steps=args.steps, threads=args.threads)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


ISA_CAPS = {
    "native": {},
    "AVX2": {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "AVX": {"ONEDNN_MAX_CPU_ISA": "AVX", "ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "AVX"},
    "SSE41": {"ONEDNN_MAX_CPU_ISA": "SSE41", "ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
}
"""``check gradients --isa``: the environment that caps oneDNN, ATen and MKL at an instruction set."""


def cmd_check_gradients(args) -> int:
    from ..training.gradcheck import check_isolated

    isas = _names(args.isa)
    bad = [i for i in isas if i not in ISA_CAPS]
    if bad:
        raise UserError(f"--isa '{bad[0]}' is not one of {', '.join(ISA_CAPS)}")
    names = list(_names(args.cases)) if args.cases else None
    threads = tuple(int(t) for t in _names(args.threads) if t.isdigit() and int(t) > 0)
    if not threads or len(threads) != len(_names(args.threads)):
        raise UserError(f"--threads '{args.threads}' must be a comma list of positive integers, e.g. 1,2")
    report = {"ok": True, "runs": []}
    for isa in isas:
        try:
            r = check_isolated(names, threads, args.batch_size, env=ISA_CAPS[isa], progress=not args.json)
        except ValueError as e:  # an unknown case, refused before any child starts
            raise UserError(f"--cases: {e}") from None
        report["runs"].append({"isa": isa, **r})
        report["ok"] &= r["ok"]
        if not args.json:
            m = r["machine"]
            print(f"{isa}: {m['cpu']}, oneDNN {m['onednn']}, ATen {m['aten_capability']}")
            for c in r["cases"]:
                if "crashed" in c:
                    line = c["crashed"]
                else:
                    line = f"max rel. error {c['max_grad_rel_error']:.1e} (tolerance {c['tolerance']:.1e})"
                    if c["unsafe_convolutions"]:
                        line += "; unsafe: " + "; ".join(c["unsafe_convolutions"])
                print(f"  {'ok  ' if c['ok'] else 'FAIL'} {c['case']:<22} {c['threads']} thread(s)  {line}")
    if args.json:
        print(json.dumps(report))
    else:
        print("all gradients agree" if report["ok"] else "some gradients disagree (FAIL above)")
    return 0 if report["ok"] else 1


def cmd_bench_sim(args) -> int:
    from ..tools.bench import bench_sim

    res = bench_sim(args.scene, seconds=args.seconds, width=args.size, batch=args.batch)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def _add_sim_and_bench(sub) -> None:
    s = sub.add_parser("sim", help="the embedded simulator").add_subparsers(dest="sim_command", required=True)
    v = s.add_parser("view", help="a PNG of a scene: agent views and the top-down navigable grid")
    _add_scene_args(v)
    v.add_argument("--out", required=True, help="PNG file to write")
    v.add_argument("--views", type=_number(int, 1, 64), default=8, help="number of views, 1-64")
    v.add_argument("--size", type=_number(int, 16, 2048), default=224, help="view size in pixels, 16-2048")
    v.add_argument("--depth", action="store_true", help="also show the depth of each view")
    v.add_argument("--mipmaps", action="store_true", help="sample minified textures from mip levels (env.mipmaps)")
    v.add_argument("--seed", type=SEED, default=0)
    v.set_defaults(func=cmd_sim_view)

    b = sub.add_parser("bench", help="performance figures as JSON").add_subparsers(dest="bench_command", required=True)
    bs = b.add_parser("sim", help="rendering frames/s (RGB + depth)")
    bs.add_argument("--scene", default="procedural:v1/10000")
    bs.add_argument("--seconds", type=_number(float, 0, 3600, lo_open=True), default=3.0)
    bs.add_argument("--size", type=_number(int, 16, 2048), default=112)
    bs.add_argument("--batch", type=_number(int, 1, 1024), default=8)
    bs.add_argument("--json", action="store_true", help="one line of JSON")
    bs.set_defaults(func=cmd_bench_sim)
    bp = b.add_parser("planner", help="ms per FMM plan, whole map vs window")
    bp.add_argument("--repeats", type=_number(int, 1, 100_000), default=30)
    bp.add_argument("--json", action="store_true", help="one line of JSON")
    bp.set_defaults(func=cmd_bench_planner)
    ba = b.add_parser("agent", help="navigator steps/s")
    ba.add_argument("--episodes", type=_number(int, 1, 420), default=3)
    ba.add_argument("--max-steps", type=_number(int, 1, 100_000), default=200)
    ba.add_argument(
        "--perception", default="oracle,debit", help="comma list of perceptions to time: oracle, matching, debit"
    )
    ba.add_argument(
        "--variants",
        default="shipped",
        help="DEBiT encoders to time with --perception debit: shipped, or variant names (random weights)",
    )
    ba.add_argument(
        "--batch-episodes",
        default="1,4,16",
        metavar="K,K,...",
        help="the default pipeline with K episodes in lockstep, on max(K) val episodes (none: not timed)",
    )
    ba.add_argument("--batch-max-steps", type=_number(int, 1, 100_000), default=100)
    ba.add_argument("--json", action="store_true", help="one line of JSON")
    ba.set_defaults(func=cmd_bench_agent)
    bt = b.add_parser("train", help="training steps/s of the mapper, pose estimator and DEBiT (model compute)")
    bt.add_argument("--models", default="mapper,pose", help="comma list: mapper, pose, debit")
    bt.add_argument("--steps", type=_number(int, 1, 10_000), default=10)
    bt.add_argument("--threads", type=_number(int, 1, 256), default=1)
    bt.add_argument("--json", action="store_true", help="one line of JSON")
    bt.set_defaults(func=cmd_bench_train)
    c = sub.add_parser("check", help="checks of this machine's kernels").add_subparsers(
        dest="check_command", required=True
    )
    cg = c.add_parser(
        "gradients",
        help="every trainable model's gradients with oneDNN against torch's own kernels (ans_debit.training.gradcheck)",
    )
    cg.add_argument("--isa", default="native", help=f"comma list of kernel caps: {', '.join(ISA_CAPS)}")
    cg.add_argument("--cases", default="", help="comma list of cases (default: all)")
    cg.add_argument("--threads", default="1,2", help="comma list of torch thread counts")
    cg.add_argument("--batch-size", type=_number(int, 1, 256), default=4)
    cg.add_argument("--json", action="store_true", help="one line of JSON")
    cg.set_defaults(func=cmd_check_gradients)
    bw = b.add_parser("sweep", help="a forked threshold sweep's wall time against one run on the same episodes")
    bw.add_argument("--episodes", type=_number(int, 1, 420), default=6)
    bw.add_argument("--thresholds", default="0.1:0.9:0.1")
    bw.add_argument("--max-steps", type=_number(int, 1, 100_000), default=1000)
    bw.add_argument("--split", default="val", choices=("val", "test"))
    bw.add_argument("--perception", default="debit", choices=("oracle", "matching", "debit"))
    bw.add_argument(
        "--independent", action="store_true", help="also time the sweep one threshold after another and compare lines"
    )
    bw.add_argument("--json", action="store_true", help="one line of JSON")
    bw.set_defaults(func=cmd_bench_sweep)
    bk = b.add_parser(
        "workers", help="worker start-up per start method (after a parallel torch op), episodes on them, records"
    )
    bk.add_argument("--workers", type=_number(int, 1, 64), default=2)
    bk.add_argument("--methods", default="forkserver,spawn,fork", help="comma list of forkserver, spawn, fork")
    bk.add_argument("--episodes", type=_number(int, 1, 420), default=2)
    bk.add_argument("--max-steps", type=_number(int, 1, 100_000), default=40)
    bk.add_argument("--mapper", default="depth", choices=("learned", "depth", "gt"))
    bk.add_argument("--pose", default="corrected", choices=("corrected", "odometry", "gt"))
    bk.add_argument("--perception", default="oracle", choices=("oracle", "matching", "debit", "none"))
    bk.add_argument(
        "--stall-s", type=_number(float, 1, 3600), default=30.0, help="the watchdog's limit (a hung start method)"
    )
    bk.add_argument(
        "--threads", type=_number(int, 1, 256), default=2, help="torch threads per worker (forked workers hang above 1)"
    )
    bk.add_argument("--json", action="store_true", help="one line of JSON")
    bk.set_defaults(func=cmd_bench_workers)
    be = b.add_parser(
        "explore-env", help="the map-level exploration environment: global steps/s, and coverage against the simulator"
    )
    be.add_argument("--scene", default="procedural:v1/5", help="scene of the speed figure")
    be.add_argument("--decisions", type=_number(int, 1, 100_000), default=40)
    be.add_argument(
        "--check-scenes",
        default="",
        help="scene sets (as eval generalization's --scenes) to replay in the full simulator (default: none)",
    )
    be.add_argument("--check-steps", type=_number(int, 25, 100_000), default=500)
    be.add_argument("--seed", type=SEED, default=0)
    be.add_argument("--json", action="store_true")
    be.set_defaults(func=cmd_bench_explore_env)
    br = b.add_parser("recording", help="--rrd cost: MB per 100 steps on disk and decoded, s/step with and without")
    br.add_argument("--episodes", type=_number(int, 1, 420), default=2)
    br.add_argument("--max-steps", type=_number(int, 1, 100_000), default=500)
    br.add_argument("--split", default="val", choices=("val", "test"))
    br.add_argument("--json", action="store_true", help="one line of JSON")
    br.set_defaults(func=cmd_bench_recording)
