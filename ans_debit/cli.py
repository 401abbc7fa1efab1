"""The ``ans-debit`` command line.

User mistakes print one line (``ans-debit: error: ...``) on stderr and exit 2, parser errors included.
Ctrl-C exits 130 and SIGTERM 143, after writing the summary of what is finished. Every numeric option is
range-checked where it is parsed; run options come from the config dataclasses (``ans_debit.config``):
the shortcut flags below and ``--set dotted.key=value`` are overrides of ``RunConfig()`` (or of a
``--config FILE``), with the defaults, types and ranges declared there.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from .errors import Terminated, UserError, begin_stop, defer, reset_stop


class UsageError(UserError):
    """A command-line parsing error."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``ans-debit: error: ...``) raised instead of printed with the usage."""

    def error(self, message: str):
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ------------------------------------------------------------------------------- option types
def _number(kind, lo=None, hi=None, lo_open=False, hi_open=False):
    """An argparse type: ``kind`` (int or float) within [lo, hi] (open ends where asked), finite."""

    def parse(text: str):
        try:
            v = int(text, 10) if kind is int else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not {'an integer' if kind is int else 'a number'}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"'{text}' is not a finite number")
        low = lo is not None and (v <= lo if lo_open else v < lo)
        high = hi is not None and (v >= hi if hi_open else v > hi)
        if low or high:
            if hi is None:
                rng = f"{'above' if lo_open else 'at least'} {lo}"
                raise argparse.ArgumentTypeError(f"{text} is too small: it must be {rng}")
            if lo is None:
                raise argparse.ArgumentTypeError(
                    f"{text} is too large: it must be {'below' if hi_open else 'at most'} {hi}"
                )
            rng = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
            raise argparse.ArgumentTypeError(f"{text} is outside {rng}")
        return v

    parse.__name__ = kind.__name__
    return parse


def _config_number(key: str):
    """An argparse type with the type and range that ``ans_debit.config`` declares for ``key``."""
    from .config import RANGES, RunConfig
    from .configtools import _split_optional, leaves

    lo, hi, lo_in, hi_in = RANGES[key]
    kind = _split_optional(leaves(RunConfig)[key])[0]
    return _number(kind, lo, None if hi == math.inf else hi, not lo_in, not hi_in)


def _choice(what: str, choices, hint: str = ""):
    def parse(text: str):
        if text not in choices:
            raise argparse.ArgumentTypeError(f"unknown {what} '{text}'; choose one of {', '.join(choices)}{hint}")
        return text

    parse.__name__ = what
    return parse


def _three_numbers(text: str):
    try:
        v = tuple(float(x) for x in text.split(","))
        if len(v) != 3 or not all(math.isfinite(x) for x in v):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not three finite numbers x,y,z (world metres)") from None
    return v


SEED = _number(int, 0, 2**63 - 1)


# ----------------------------------------------------------------------------------- helpers
def _scene_arg(args):
    from .sim.meshio import SceneLoadError
    from .sim.scenes import load_scene

    try:
        return load_scene(args.scene, up=args.up, scale=args.scale, start=args.start)
    except SceneLoadError as e:
        raise UserError(str(e)) from None


def _check_out(path: str) -> Path:
    """An output file path whose folder exists and is writable (checked by creating a probe file)."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"output folder '{parent}' does not exist; create it or choose another path")
    if p.is_dir():
        raise UserError(f"output '{p}' is a directory; give a file name")
    probe = p.with_name(p.name + ".tmp")
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write '{p}': {e.strerror}") from None
    return p


# ------------------------------------------------------------------------------------ run config
# shortcut flag -> (dotted config key, argparse type factory, help)
SHORTCUTS = {
    "--episodes": (
        "episodes.num_episodes",
        lambda: _config_number("episodes.num_episodes"),
        "number of episodes, taken across difficulty bins and scenes (default: the whole set)",
    ),
    "--split": (
        "episodes.split",
        lambda: _choice("split", ("val", "test", "train"), ", or give --episodes-file"),
        "val or test (shipped episodes) or train (drawn on the fly)",
    ),
    "--episodes-file": ("episodes.file", lambda: str, "a habitat episode file instead of a split"),
    "--task": ("episodes.task", lambda: _choice("task", ("imagenav", "instance_imagenav")), "the task"),
    "--agent": (
        "agent.kind",
        lambda: _choice("agent", ("ans", "shortest-path")),
        "ans (the navigator) or shortest-path (the privileged oracle agent)",
    ),
    "--threshold": (
        "agent.switch.threshold",
        lambda: _config_number("agent.switch.threshold"),
        "visibility threshold T in [0, 1]",
    ),
    "--mapper": ("agent.mapper", None, None),
    "--pose": ("agent.pose", None, None),
    "--perception": ("agent.perception", None, None),
    "--policy": ("agent.policy", None, None),
    "--checkpoint": (
        "agent.debit.checkpoint",
        lambda: str,
        "the DEBiT checkpoint of --perception debit (default: the shipped encoder)",
    ),
    "--perception-noise": (
        "agent.oracle.noise",
        lambda: _config_number("agent.oracle.noise"),
        "noise level of the oracle perception",
    ),
    "--noise": (
        "env.odometry.model",
        lambda: _choice("noise", ("locobot", "parametric", "none")),
        "actuation and odometry noise: locobot (ANS's LoCoBot fits), parametric (odometry only) or none",
    ),
    "--odometry-noise": (
        "env.odometry.noise_level",
        lambda: _config_number("env.odometry.noise_level"),
        "scale of the --noise model (0 = none, 1 = its nominal magnitude)",
    ),
    "--max-steps": ("env.max_steps", lambda: _config_number("env.max_steps"), "episode step cap"),
    "--seed": ("seed", lambda: SEED, "run seed: every episode's randomness comes from (seed, index)"),
    "--scenes-dir": ("episodes.scenes_dir", lambda: str, "where mesh files named by an episode file live"),
    "--up": ("episodes.up", lambda: _choice("up axis", ("y", "z")), "up axis of mesh scenes named by episodes"),
}


def _add_run_args(r, threshold: bool = True) -> None:
    from .components import REGISTRY, choices_help
    from .config import RunConfig
    from .configtools import get_value

    default = RunConfig()
    for flag, (key, typ, help_) in SHORTCUTS.items():
        if flag == "--threshold" and not threshold:
            continue
        if typ is None:  # a component kind: choices and help from the registry
            kind = key.split(".")[1]

            def typ(k=kind):
                return _choice(k, tuple(REGISTRY[k]))

            help_ = choices_help(kind)
        r.add_argument(
            flag,
            type=typ(),
            default=None,
            metavar=flag.strip("-").upper().replace("-", "_"),
            help=f"{help_} (default: {get_value(default, key)}; config key {key})",
        )
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config field, e.g. --set agent.switch.gate_m=1.0 (repeatable; "
        "'ans-debit config --list' shows every key)",
    )
    r.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="start from this config (e.g. a run's config.json) instead of the defaults",
    )
    r.add_argument("--out", default=None, help="run directory (default runs/<kind>-<time>)")
    r.add_argument(
        "--workers", type=_number(int, 1, 256), default=1, help="worker processes (results do not depend on it)"
    )
    r.add_argument("--resume", action="store_true", help="continue an existing run directory")
    r.add_argument("--json", action="store_true", help="print the summary as strict JSON on stdout")


def _base_config(path: str | None):
    from .config import RunConfig, with_added_keys
    from .configtools import ConfigError, from_dict

    if path is None:
        return RunConfig()
    try:
        data = json.loads(Path(path).read_text())
    except OSError as e:
        raise UserError(f"cannot read --config '{path}': {e.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"--config '{path}' is not JSON: {e}") from None
    if isinstance(data, dict) and isinstance(data.get("config"), dict) and "agent" not in data:
        data = data["config"]  # a summary.json or sweep.json holds the config under "config"
    try:
        return from_dict(RunConfig, with_added_keys(data))
    except ConfigError as e:
        raise UserError(f"--config '{path}': {e}") from None


def _run_config(args):
    """The run config of a ``run``/``sweep``/``config`` command line: the base, shortcuts, then --set."""
    from .config import RESOLVED_KEYS
    from .configtools import ConfigError, apply_override, with_value

    cfg = _base_config(getattr(args, "config", None))
    for flag, (key, _t, _h) in SHORTCUTS.items():
        v = getattr(args, flag.strip("-").replace("-", "_"), None)
        if v is not None:
            cfg = with_value(cfg, key, v)
            if key == "episodes.file":
                cfg = with_value(cfg, "episodes.split", None)
    for a in args.set:
        if a.partition("=")[0].strip() in RESOLVED_KEYS:
            raise UserError(f"--set {a}: '{a.partition('=')[0].strip()}' is recorded by the runner, not set")
        try:
            cfg = apply_override(cfg, a)
        except ConfigError as e:
            raise UserError(f"--set {a}: {e}") from None
    return cfg


def _recording_target(args) -> Path | None:
    """The folder this run's recording goes to (one ``episode-NNN.rrd`` per episode), checked with the
    rest of ``--rrd``/``--spawn`` before anything is written. A folder that already holds a recording is
    refused unless ``--resume``: then the finished episodes' files stay as they are and the missing
    episodes are recorded beside them. ``--spawn`` opens rerun's native viewer in a window: refused up front
    where there is no screen."""
    if (args.rrd or args.spawn) and args.workers > 1:
        raise UserError("a rerun recording (--rrd/--spawn) is made by one process; use --workers 1 with it")
    if args.spawn and sys.platform.startswith("linux"):
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise UserError(
                "--spawn opens a viewer window and this machine has no screen (DISPLAY is unset); record with "
                "--rrd FOLDER and open it with 'rerun FOLDER/*.rrd' where there is one, or serve one episode to a "
                "browser with 'rerun --serve-web FOLDER/episode-000.rrd'"
            )
    if not args.rrd:
        return None
    p = Path(args.rrd)
    if p.suffix == ".rrd" or p.is_file():
        raise UserError(
            f"--rrd takes a folder (each episode is recorded to FOLDER/episode-NNN.rrd), not the file '{p}'; "
            f"give e.g. --rrd {p.with_suffix('')}"
        )
    if p.is_dir() and any(p.glob("episode-*.rrd")) and not args.resume:
        raise UserError(
            f"--rrd '{p}' already holds a recording; choose another folder, remove it, or pass --resume to "
            "record the missing episodes beside it"
        )
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".write-test"
        with open(probe, "ab"):
            pass
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write the recording folder '{p}': {e.strerror}") from None
    return p


def cmd_run(args) -> int:
    from .rundir import dumps
    from .runner import run_episodes

    cfg = _run_config(args)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("run-%Y%m%d-%H%M%S")
    rrd = _recording_target(args)
    factory = None
    if rrd is not None or args.spawn:

        def factory():
            from viz.recorder import RerunRecorder

            return RerunRecorder(rrd, spawn=args.spawn)

    try:
        summary = run_episodes(
            cfg, out, workers=args.workers, resume=args.resume, recorder_factory=factory, show_progress=not args.json
        )
    except (KeyboardInterrupt, Terminated) as e:
        code = 143 if isinstance(e, Terminated) else 130
        print(f"ans-debit: interrupted; the summary of the finished episodes is in {out}", file=sys.stderr)
        return code
    if args.json:
        print(dumps({k: v for k, v in summary.items() if k != "config"}))
    else:

        def f(k, fmt):
            v = summary.get(k)
            return "-" if v is None else format(v, fmt)

        print(
            f"{summary['episodes']} episodes: SR {f('success_rate', '.3f')}  SPL {f('spl', '.3f')}  "
            f"soft-SPL {f('soft_spl', '.3f')}  DTG {f('distance_to_goal', '.2f')} m  -> {out}"
        )
    return 0


def cmd_sweep(args) -> int:
    from .rundir import dumps
    from .runner import parse_thresholds, run_sweep

    ts = parse_thresholds(args.thresholds)
    cfg = _run_config(args)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("sweep-%Y%m%d-%H%M%S")
    rrd = _recording_target(args)
    factory = None
    if rrd is not None or args.spawn:

        def factory(t, name):
            from viz.recorder import RerunRecorder

            return RerunRecorder(rrd / name if rrd is not None else None, spawn=args.spawn, name=f"T={t:g}")

    try:
        rows = run_sweep(
            cfg,
            ts,
            out,
            workers=args.workers,
            resume=args.resume,
            show_progress=not args.json,
            recorder_factory=factory,
        )
    except (KeyboardInterrupt, Terminated) as e:
        code = 143 if isinstance(e, Terminated) else 130
        print(f"ans-debit: interrupted; finished thresholds are in {out} (continue with --resume)", file=sys.stderr)
        return code
    if rrd is not None:
        _sweep_recording_index(rrd, ts)
    if args.json:
        print(dumps(rows))
    else:
        print((out / "sweep.md").read_text())
    return 0


def _sweep_recording_index(rrd: Path, thresholds: list[float]) -> None:
    """``FOLDER/README.md`` of a sweep's recording: a folder per threshold, and how to compare them."""
    from .rundir import atomic_write_text
    from .runner import threshold_name

    lines = [
        "# Threshold sweep recording: a folder per threshold, a rerun recording per episode",
        "",
        f"Compare one episode across thresholds in one viewer: `rerun {rrd}/T_*/episode-000.rrd`",
        "(the recordings list on the left names each by its threshold). All of one threshold:",
        f"`rerun {rrd}/{threshold_name(thresholds[0])}/*.rrd`.",
        "",
        "| T | folder |",
        "|---|---|",
        *[f"| {t:g} | {threshold_name(t)}/ |" for t in thresholds],
    ]
    atomic_write_text(rrd / "README.md", "\n".join(lines) + "\n")


def cmd_config(args) -> int:
    from .config import RANGES, RESOLVED_KEYS, RunConfig, check
    from .configtools import ConfigError, get_value, leaves, to_dict

    cfg = _run_config(args)
    if args.list:
        for key, tp in leaves(RunConfig).items():
            rng = RANGES.get(key)
            extra = f"  range {list(rng[:2])}" if rng else ""
            note = "  (recorded by the runner)" if key in RESOLVED_KEYS else ""
            name = getattr(tp, "__name__", str(tp).replace("typing.", ""))
            print(f"{key} = {json.dumps(get_value(cfg, key))}  [{name}]{extra}{note}")
        return 0
    try:
        check(cfg)
    except ConfigError as e:
        raise UserError(str(e)) from None
    print(json.dumps(to_dict(cfg), indent=2))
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

    res = bench_agent(
        episodes=args.episodes,
        max_steps=args.max_steps,
        perceptions=tuple(p.strip() for p in args.perception.split(",") if p.strip()),
        variants=tuple(v.strip() for v in args.variants.split(",") if v.strip()),
    )
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def cmd_bench_recording(args) -> int:
    from .bench import bench_recording

    res = bench_recording(episodes=args.episodes, max_steps=args.max_steps, split=args.split)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def cmd_bench_train(args) -> int:
    from .bench import bench_train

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
    from .gradcheck import check_isolated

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
    from .bench import bench_sim

    res = bench_sim(args.scene, seconds=args.seconds, width=args.size, batch=args.batch)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


# ----------------------------------------------------------------------------------------- episodes
def _bins(text: str) -> tuple[str, ...]:
    from .sim.episodes import DIFFICULTY_BINS

    bins = tuple(b.strip() for b in text.split(",") if b.strip())
    if not bins:
        raise argparse.ArgumentTypeError(f"'{text}' names no difficulty bin; choose from {', '.join(DIFFICULTY_BINS)}")
    bad = [b for b in bins if b not in DIFFICULTY_BINS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown difficulty bin '{bad[0]}'; choose from {', '.join(DIFFICULTY_BINS)}")
    if len(set(bins)) != len(bins):
        raise argparse.ArgumentTypeError(f"'{text}' names a bin twice")
    return bins


def cmd_episodes_generate(args) -> int:
    from tqdm import tqdm

    from .sim.episodes import EpisodeGenConfig, generate_episodes, generate_instance_episodes, write_episodes
    from .sim.render import Renderer

    out = _check_out(args.out)
    scene = _scene_arg(args)
    gen = generate_instance_episodes if args.task == "instance_imagenav" else generate_episodes
    with tqdm(total=args.n, desc="episodes", unit="ep", disable=None) as bar:
        try:
            eps = gen(
                scene,
                args.n,
                args.seed,
                EpisodeGenConfig(bins=args.bins),
                renderer=Renderer(scene),
                progress=bar.update,
            )
        except ValueError as e:
            raise UserError(str(e)) from None
    _write_episodes(eps, out, write_episodes)
    print(f"wrote {len(eps)} episodes to {out}")
    return 0


def _write_episodes(eps, out: Path, write_episodes) -> None:
    try:
        write_episodes(eps, out)
    except OSError as e:
        raise UserError(f"cannot write '{out}': {e.strerror}") from None


def cmd_episodes_make_split(args) -> int:
    """The committed command that makes the shipped episode sets (one scene after another)."""
    from tqdm import tqdm

    from .sim.episodes import EpisodeGenConfig, generate_episodes, generate_instance_episodes, write_episodes
    from .sim.render import Renderer
    from .sim.scenes import load_scene, split_scene_ids

    out = _check_out(args.out)
    ids = split_scene_ids(args.split)
    if args.scenes > len(ids):
        raise UserError(f"--scenes {args.scenes}: the {args.split} split has {len(ids)} scenes")
    ids = ids[: args.scenes]
    gen = generate_instance_episodes if args.task == "instance_imagenav" else generate_episodes
    eps = []
    for k, sid in enumerate(tqdm(ids, desc=f"{args.split} scenes", disable=None)):
        scene = load_scene(sid)
        eps += gen(
            scene,
            args.per_bin * len(args.bins),
            args.seed + k,
            EpisodeGenConfig(bins=args.bins),
            renderer=Renderer(scene),
            id_prefix=f"{args.split}-{scene.meta['seed']}-",
        )
    _write_episodes(eps, out, write_episodes)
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


def cmd_episodes_validate(args) -> int:
    """Every problem of an episode file: exit 0 when there is none, 1 otherwise."""
    from tqdm import tqdm

    from .sim.episode_checks import file_problems, scene_problems
    from .sim.scenes import load_scene

    eps, probs = file_problems(args.file, args.task)
    if eps and not args.no_scenes:
        with tqdm(total=len(eps), desc="checking on scenes", unit="ep", disable=True if args.json else None) as bar:
            probs += scene_problems(
                eps,
                args.file,
                lambda sid: load_scene(sid, up=args.up, scenes_dir=args.scenes_dir),
                args.geodesic_tolerance_m,
                args.geodesic_tolerance_rel,
                progress=bar.update,
            )
    if args.json:
        print(json.dumps({"file": args.file, "episodes": len(eps), "problems": [p._asdict() for p in probs]}))
    else:
        for p in probs:
            print(p)
        print(f"{args.file}: {len(eps)} episodes read, {len(probs)} problem{'s' if len(probs) != 1 else ''}")
    return 1 if probs else 0


# ---------------------------------------------------------------------------------------- perception
def _scene_list(args) -> list[str]:
    from .sim.scenes import split_scene_ids

    if args.scenes:
        return [s.strip() for s in args.scenes.split(",") if s.strip()]
    ids = split_scene_ids(args.split)
    return ids[: args.max_scenes] if args.split != "train" else ids[: args.max_scenes]


def _pair_set(args, show_progress=True):
    """The pair set of an eval command: a folder, or pairs made on the fly from scenes."""
    from .pairs import read_negatives, read_pair_set

    if args.pairs_dir:
        try:
            ps, meta = read_pair_set(args.pairs_dir)
            negatives = read_negatives(args.pairs_dir)
        except ValueError as e:
            raise UserError(str(e)) from None
        return ps, {**meta, **({"negatives": negatives} if negatives is not None else {})}
    return _make_pairs(args, show_progress)


def _make_pairs(args, show_progress=True):
    from dataclasses import asdict

    from tqdm import tqdm

    from .pairs import PoolConfig, PoolError, build_pools, negatives_from_pools, pairs_from_pools
    from .sim.meshio import SceneLoadError

    scenes = _scene_list(args)
    cfg = PoolConfig(goals=args.goals, goal_camera=args.goal_camera)
    try:
        with tqdm(total=len(scenes), desc="view pools", unit="scene", disable=None if show_progress else True) as bar:
            pools = build_pools(
                scenes,
                cfg,
                args.seed,
                workers=args.workers,
                up=args.up,
                scenes_dir=args.scenes_dir,
                progress=bar.update,
            )
        ps, names = pairs_from_pools(pools, args.pairs, args.seed)
        n_neg = args.pairs // 2 if args.negatives is None else args.negatives
        negatives = negatives_from_pools(pools, n_neg, args.seed) if n_neg else None
    except SceneLoadError as e:
        raise UserError(str(e)) from None
    except PoolError as e:
        raise UserError(str(e)) from None
    meta = {"pool_config": asdict(cfg), "seed": args.seed, "scenes": names, "pairs": len(ps.v)}
    return ps, {**meta, **({"negatives": negatives} if negatives is not None else {})}


def cmd_pairs_make(args) -> int:
    from .pairs import write_pair_set

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise UserError(f"'{out}' already exists and is not empty; choose another --out")
    ps, meta = _make_pairs(args)
    negatives = meta.pop("negatives", None)
    try:
        doc = write_pair_set(out, ps, meta.pop("scenes"), meta, negatives)
    except OSError as e:
        raise UserError(f"cannot write the pair set to '{out}': {e.strerror}") from None
    keys = ("pairs", "per_part", "v_mean", "v_positive_fraction", "sha256", "same_apartment_negatives")
    print(json.dumps({k: doc[k] for k in keys if k in doc}))
    return 0


def cmd_eval_mapper(args) -> int:
    import time as _time
    from dataclasses import replace

    import numpy as np

    from mapping.checkpoints import WEIGHTS, load_mapper, resolve
    from perception.checkpoints import CheckpointError
    from viz.figures import mapper_figure

    from .mapper_training import MapperDataConfig, frame_metrics, predict_frames, val_frames
    from .rundir import atomic_write_text, dumps
    from .training import _file_sha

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
    from .sim.occupancy_labels import LABELS

    data = MapperDataConfig(val_frames=args.frames, camera=camera, label=args.label)
    t0 = _time.perf_counter()
    frames = val_frames(data, 0, args.split, args.scenes, extra_labels=LABELS)
    pred = predict_frames(model, frames["rgb"])
    res: dict = {"checkpoint": str(path), "sha256": _file_sha(path), "design": model.config.design}
    res["obstacle_threshold"] = model.obstacle_threshold
    res.update(split=args.split, scenes=args.scenes, label=args.label, **frame_metrics(pred, frames["ego"]))
    # the naive reference: every frame gets the per-cell majority patch of frames from two train apartments
    train = val_frames(MapperDataConfig(val_frames=10**9, camera=camera), 0, "train", 2, extra_labels=LABELS)
    const = {k: (train[f"ego_{k}"].mean(0) > 0.5).astype(np.uint8) for k in LABELS}
    res["constant"] = frame_metrics(np.broadcast_to(const[args.label], pred.shape), frames["ego"])
    res["by_label"] = {
        k: {
            **frame_metrics(pred, frames[f"ego_{k}"]),
            "constant": frame_metrics(np.broadcast_to(const[k], pred.shape), frames[f"ego_{k}"]),
        }
        for k in LABELS
    }
    res["seconds"] = round(_time.perf_counter() - t0, 1)
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        k = np.linspace(0, len(pred) - 1, 8).astype(int)
        names = {"depth": "depth projection", "visible": "true, visible", "anticipated": "true, anticipated"}
        shown = {names[n]: frames[f"ego_{n}"][k] for n in ("depth", "visible")}
        if args.label == "anticipated":
            shown[names["anticipated"]] = frames["ego_anticipated"][k]
        mapper_figure(out / "mapper-frames.png", frames["rgb"][k], pred[k], shown, f"{path.name}, {args.split}")
    if args.episodes:
        from .config import RunConfig, check
        from .runner import run_episodes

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
        res["episodes"] = {
            "run": str(run_dir),
            "count": s.get("episodes"),
            "map_obstacle_iou": s.get("map_obstacle_iou"),
            "explored_area_error_m2": s.get("explored_area_error_m2"),
            "explored_area_abs_error_m2": s.get("explored_area_abs_error_m2"),
            "success_rate": s.get("success_rate"),
        }
    if out is not None:
        atomic_write_text(out / "eval-mapper.json", dumps(res, indent=2) + "\n")
    print(dumps(res, indent=None if args.json else 2))
    return 0


def cmd_eval_rpev(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from perception.rpev_metrics import evaluate, negative_scores, rotation_error_deg
    from viz.figures import rpev_figure

    from . import predictors as P
    from .pairs import PART_NAMES
    from .rundir import dumps

    if args.checkpoint and args.predictor:
        raise UserError("give --checkpoint FILE or --predictor NAME (constant, oracle, matching), not both")
    checkpoint = args.checkpoint
    if not args.predictor:
        from perception.checkpoints import CheckpointError, resolve

        try:  # no choice: the shipped encoder
            checkpoint = str(resolve(args.checkpoint))
        except CheckpointError as e:
            raise UserError(str(e)) from None
    cal = None
    if args.range_calibration:
        from perception.calibration import CalibrationError, load

        if args.predictor:
            raise UserError("--range-calibration applies to a DEBiT checkpoint, not to --predictor")
        try:
            cal = load(args.range_calibration)
        except CalibrationError as e:
            raise UserError(str(e)) from None
    ps, meta = _pair_set(args, not args.json)
    negatives = meta.pop("negatives", None)
    name = args.predictor or "debit"
    quiet = True if args.json else None

    def predict(pairs, what: str) -> dict:
        with tqdm(total=len(pairs.v), desc=f"{name} {what}", unit="pair", disable=quiet) as bar:
            if name == "oracle":
                return P.predict_oracle(pairs)
            if name == "constant":
                return P.predict_constant(pairs, P.train_pairs())
            if name == "matching":
                return P.predict_matching(pairs, P.calibrated_matching_config(P.train_pairs()), progress=bar.update)
            from perception.checkpoints import CheckpointError

            try:
                return P.predict_checkpoint(pairs, checkpoint, progress=bar.update)
            except CheckpointError as e:
                raise UserError(str(e)) from None

    raw = predict(ps, "predictions")
    pred = raw
    if cal is not None:
        from perception.calibration import apply

        pred = {**raw, "t": apply(raw["t"], cal)}
    labels = {"t": ps.t, "R": ps.R, "v": ps.v}
    res = evaluate(pred, labels, ps.part, PART_NAMES, tau=args.tau)
    res.update(predictor=name, sees_depth=P.SEES_DEPTH[name], checkpoint=checkpoint, pairs_sha256=meta.get("sha256"))
    if cal is not None:
        res["range_calibration"] = str(args.range_calibration)
    if args.calibration_out:
        from perception.calibration import CalibrationError, fit

        from .rundir import atomic_write_text
        from .training import _file_sha

        try:
            doc = fit(
                raw["t"],
                ps.t,
                ps.v,
                np.asarray(raw["v"]),
                tau=args.tau,
                min_v=args.calibration_min_v,
                per_knot=args.calibration_per_knot,
            )
        except CalibrationError as e:
            raise UserError(str(e)) from None
        doc.update(
            predictor=name,
            checkpoint=checkpoint,
            checkpoint_sha256=_file_sha(Path(checkpoint)) if checkpoint else None,
            pairs_sha256=meta.get("sha256"),
        )
        try:
            atomic_write_text(Path(args.calibration_out), dumps(doc, indent=2) + "\n")
        except OSError as e:
            raise UserError(f"cannot write the calibration to '{args.calibration_out}': {e.strerror}") from None
    neg = predict(negatives, "same-apartment negatives") if negatives is not None else None
    neg_v = neg["v"] if neg is not None else None
    if neg_v is not None:
        res["same_apartment_negatives"] = negative_scores(neg_v)
    if args.profile_out:
        from .noise_profile import make_profile
        from .rundir import atomic_write_text

        prof = make_profile(
            pred,
            ps,
            neg_v,
            source=f"{name} {checkpoint or ''} on {meta.get('sha256', '')[:12]}",
            negatives_t=None if neg is None else neg["t"],
        )
        try:
            atomic_write_text(Path(args.profile_out), dumps(prof, indent=2) + "\n")
        except OSError as e:
            raise UserError(f"cannot write the profile to '{args.profile_out}': {e.strerror}") from None
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        t_err = np.linalg.norm(pred["t"] - ps.t, axis=1)
        r_err = rotation_error_deg(np.asarray(pred["R"]), ps.R.astype(float))
        rpev_figure(
            out / f"rpev-{name}.png", name, np.asarray(pred["v"]), ps.v, t_err, r_err, ps.geodesic, ps.v > args.tau
        )
        (out / f"rpev-{name}.json").write_text(dumps(res, indent=2) + "\n")
    print(
        dumps(res)
        if args.json
        else dumps(
            {k: res[k] for k in ("predictor", "pairs", "pose_acc_1m10deg", "pose_acc_2m20deg", "vis_acc", "vis_mae")}
        )
    )
    return 0


def cmd_eval_scaling(args) -> int:
    from tqdm import tqdm

    from . import scaling
    from .pairs import read_pair_set
    from .rundir import dumps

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


def cmd_perception_describe(args) -> int:
    import time as _time
    from dataclasses import asdict

    import torch

    from perception.config import variant
    from perception.model import Binocular

    try:
        cfg = variant(args.variant)
    except ValueError as e:
        raise UserError(str(e)) from None
    model = Binocular(cfg).eval()
    groups = model.parameter_groups()
    res = {
        "variant": cfg.variant,
        "config": asdict(cfg),
        "params_binocular": groups["binocular"],
        "params_rpev_head": groups["rpev_head"],
        "params_total": sum(groups.values()),
    }
    if args.time:
        torch.set_num_threads(args.threads)
        x = torch.rand(1, 3, cfg.img_size, cfg.img_size)
        with torch.no_grad():
            goal = model.encode(x)
            for _ in range(3):
                model.rpev(x, goal)
            n, t0 = 0, _time.perf_counter()
            while _time.perf_counter() - t0 < args.seconds:
                model.rpev(x, goal)
                n += 1
            res["ms_per_step_cached_goal"] = round((_time.perf_counter() - t0) / n * 1000, 2)
            n, t0 = 0, _time.perf_counter()
            while _time.perf_counter() - t0 < args.seconds:
                model.rpev(x, x)
                n += 1
            res["ms_per_step_uncached"] = round((_time.perf_counter() - t0) / n * 1000, 2)
            res["threads"] = args.threads
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def _read_image(path: str):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"cannot read the image '{path}'; give a PNG or JPEG file")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _model_for(args):
    from perception.checkpoints import CheckpointError
    from perception.inference import load_model

    try:
        return load_model(args.checkpoint)
    except CheckpointError as e:
        raise UserError(str(e)) from None


def cmd_perception_features(args) -> int:
    import numpy as np

    from perception.inference import features

    out = _check_out(args.out)
    model = _model_for(args)
    f = features(model, _read_image(args.obs), _read_image(args.goal))
    tmp = out.with_name(out.name + ".tmp.npz")
    try:
        np.savez(tmp, **f)
        tmp.replace(out)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise UserError(f"cannot write '{out}': {e.strerror}") from None
    print(json.dumps({k: list(v.shape) for k, v in f.items()} | {"out": str(out)}))
    return 0


def cmd_perception_predict(args) -> int:
    from perception.inference import predict

    r = predict(_model_for(args), _read_image(args.obs), _read_image(args.goal))
    print(
        json.dumps(
            {
                "t": [round(float(x), 6) for x in r.t],
                "R": [[round(float(x), 6) for x in row] for row in r.R],
                "v": round(r.v, 6),
            }
        )
    )
    return 0


def _command_line(args) -> str:
    import shlex

    argv = getattr(args, "argv", None)
    return " ".join(["ans-debit", *(shlex.quote(str(a)) for a in (sys.argv[1:] if argv is None else argv))])


def train_configs(args):
    """(TrainConfig, DataConfig) of parsed ``train croco|rpev`` arguments."""
    from dataclasses import replace

    from perception.train import TrainConfig

    from .pairs import PoolConfig
    from .training import DataConfig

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
        workers=args.workers,
        val_scenes=args.val_scenes,
        val_pairs=args.val_pairs,
        pool=PoolConfig(goals=args.goals, goal_camera=args.goal_camera),
    )
    return cfg, data


def _run_trainer(train, cfg, data, out: Path, args) -> int:
    """Run a ``train`` command's trainer; Ctrl-C or SIGTERM says where the train state is."""
    from .rundir import dumps

    try:
        res = train(cfg, data, out, resume=args.resume, show_progress=not args.json, command=_command_line(args))
    except (KeyboardInterrupt, Terminated) as e:
        print(f"ans-debit: interrupted; the train state is in {out} (continue with --resume)", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    print(dumps({"out": str(out), **res}))
    return 0


def cmd_train(args) -> int:
    from .training import default_out, train

    cfg, data = train_configs(args)
    out = Path(args.out) if args.out else default_out(cfg.task)
    return _run_trainer(train, cfg, data, out, args)


"""Settings added after runs were made, and the value those runs had."""


def command_from_config(doc: dict, out: str) -> str | None:
    """The ``ans-debit train`` command that makes a run with exactly the config ``doc`` (config.json), every
    setting spelled out; None when some setting has no flag (the command would make another run)."""
    import shlex
    from dataclasses import asdict

    from .rundir import dumps
    from .training import FLAGS, LEGACY, get_key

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
    cfg, data = train_configs(build_parser().parse_args(argv))
    made = json.loads(dumps({"train": asdict(cfg), "data": asdict(data)}))
    for key, old in LEGACY.items():  # a setting added later: absent from older configs, which ran as `old`
        sec, name = key.split(".")
        if name not in doc[sec] and made[sec].get(name) == old:
            del made[sec][name]
    if made != json.loads(dumps(doc)):
        return None
    return " ".join(["ans-debit", *(shlex.quote(a) for a in argv)])


def cmd_train_export(args) -> int:
    from .rundir import dumps
    from .training import export

    try:
        task = json.loads((Path(args.run) / "config.json").read_text())["train"]["task"]
    except (OSError, ValueError, KeyError, TypeError):
        task = None
    if task in ("mapper", "pose"):
        from .mapper_training import export as export_mapper

        print(dumps(export_mapper(Path(args.run), Path(args.out), half=args.half)))
        return 0

    print(dumps(export(Path(args.run), Path(args.out), half=args.half, command_of=command_from_config)))
    return 0


# ------------------------------------------------------------------------------------------- parser
def _add_scene_args(p):
    p.add_argument(
        "--scene", required=True, help="procedural:v1/<seed>, or a .glb/.gltf/.obj/.ply mesh, or a ROS map.yaml"
    )
    p.add_argument(
        "--up",
        type=_choice("up axis", ("y", "z")),
        default="y",
        help="up axis of a mesh file (default y, the glTF convention)",
    )
    p.add_argument(
        "--scale",
        type=_number(float, 0, 1e6, lo_open=True),
        default=1.0,
        help="scale factor for a mesh file, > 0 (default 1)",
    )
    p.add_argument(
        "--start",
        type=_three_numbers,
        default=None,
        help="x,y,z world point: use the floor under it and its navigable component (default: the largest)",
    )


def _add_recording_args(p) -> None:
    p.add_argument(
        "--rrd",
        default=None,
        metavar="FOLDER",
        help="record every episode for rerun: FOLDER/episode-NNN.rrd (a sweep: FOLDER/T_<t>/...), with an index",
    )
    p.add_argument("--spawn", action="store_true", help="open a rerun viewer and stream the episodes to it")


def _add_run_commands(sub) -> None:
    r = sub.add_parser("run", help="run the navigator over an episode set and write a run directory")
    _add_run_args(r)
    _add_recording_args(r)
    r.set_defaults(func=cmd_run)

    sw = sub.add_parser("sweep", help="threshold sensitivity: one run per T, sweep.csv/md/png")
    sw.add_argument("--thresholds", required=True, help="lo:hi:step (e.g. 0.1:0.9:0.1) or a list (0.2,0.5,0.8)")
    _add_run_args(sw, threshold=False)
    _add_recording_args(sw)
    sw.set_defaults(func=cmd_sweep)

    c = sub.add_parser("config", help="print the complete run config (defaults plus overrides) as JSON")
    _add_run_args(c)
    c.add_argument("--list", action="store_true", help="one line per key: value, type and range")
    c.set_defaults(func=cmd_config)


def _add_sim_and_bench(sub) -> None:
    s = sub.add_parser("sim", help="the embedded simulator").add_subparsers(dest="sim_command", required=True)
    v = s.add_parser("view", help="a PNG of a scene: agent views and the top-down navigable grid")
    _add_scene_args(v)
    v.add_argument("--out", required=True, help="PNG file to write")
    v.add_argument("--views", type=_number(int, 1, 64), default=8, help="number of views, 1-64")
    v.add_argument("--size", type=_number(int, 16, 2048), default=224, help="view size in pixels, 16-2048")
    v.add_argument("--depth", action="store_true", help="also show the depth of each view")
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
        help="every trainable model's gradients with oneDNN against torch's own kernels (ans_debit.gradcheck)",
    )
    cg.add_argument("--isa", default="native", help=f"comma list of kernel caps: {', '.join(ISA_CAPS)}")
    cg.add_argument("--cases", default="", help="comma list of cases (default: all)")
    cg.add_argument("--threads", default="1,2", help="comma list of torch thread counts")
    cg.add_argument("--batch-size", type=_number(int, 1, 256), default=4)
    cg.add_argument("--json", action="store_true", help="one line of JSON")
    cg.set_defaults(func=cmd_check_gradients)
    br = b.add_parser("recording", help="--rrd cost: MB per 100 steps on disk and decoded, s/step with and without")
    br.add_argument("--episodes", type=_number(int, 1, 420), default=2)
    br.add_argument("--max-steps", type=_number(int, 1, 100_000), default=500)
    br.add_argument("--split", default="val", choices=("val", "test"))
    br.add_argument("--json", action="store_true", help="one line of JSON")
    br.set_defaults(func=cmd_bench_recording)


def _add_episodes(sub) -> None:
    from .sim.scenes import VAL_SEEDS

    e = sub.add_parser("episodes", help="episode sets").add_subparsers(dest="episodes_command", required=True)
    task = _choice("task", ("imagenav", "instance_imagenav"))
    g = e.add_parser("generate", help="generate episodes in one scene")
    _add_scene_args(g)
    g.add_argument("--n", type=_number(int, 1, 1_000_000), required=True, help="number of episodes")
    g.add_argument("--seed", type=SEED, required=True)
    g.add_argument("--out", required=True, help="episode file (.json.gz)")
    g.add_argument(
        "--bins",
        type=_bins,
        default=("easy", "medium", "hard"),
        help="difficulty bins, comma-separated (easy, medium, hard, extra)",
    )
    g.add_argument("--task", type=task, default="imagenav")
    g.set_defaults(func=cmd_episodes_generate)
    ms = e.add_parser("make-split", help="the shipped episode set of a split (scenes of the split, per-bin counts)")
    ms.add_argument("--split", type=_choice("split", ("val", "test")), required=True)
    ms.add_argument("--task", type=task, default="imagenav")
    ms.add_argument("--scenes", type=_number(int, 1, 100), default=len(VAL_SEEDS))
    ms.add_argument("--per-bin", type=_number(int, 1, 100_000), default=10)
    ms.add_argument("--bins", type=_bins, default=("easy", "medium", "hard"))
    ms.add_argument("--seed", type=SEED, default=0)
    ms.add_argument("--out", required=True)
    ms.set_defaults(func=cmd_episodes_make_split)
    i = e.add_parser("info", help="count, scenes, difficulty histogram, geodesic statistics")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_episodes_info)
    va = e.add_parser("validate", help="check an episode file (and each episode on its scene); list every problem")
    va.add_argument("file")
    va.add_argument("--task", type=task, default=None, help="the task the file must hold (default: inferred)")
    va.add_argument("--scenes-dir", default=None, help="where the mesh files named by the episodes live")
    va.add_argument("--up", type=_choice("up axis", ("y", "z")), default="y", help="up axis of those meshes")
    va.add_argument("--no-scenes", action="store_true", help="check the file only, without loading scenes")
    va.add_argument("--geodesic-tolerance-m", type=_number(float, 0), default=0.3)
    va.add_argument("--geodesic-tolerance-rel", type=_number(float, 0), default=0.1)
    va.add_argument("--json", action="store_true")
    va.set_defaults(func=cmd_episodes_validate)


def _add_pair_source(p, default_pairs: int) -> None:
    from .pairs import GOAL_CAMERAS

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


def _add_perception(sub) -> None:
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
    pe = sub.add_parser("perception", help="the DEBiT encoder").add_subparsers(dest="perception_command", required=True)
    de = pe.add_parser("describe", help="a variant's configuration and parameter counts")
    de.add_argument("--variant", default="debit-t")
    de.add_argument("--time", action="store_true", help="also measure ms per step (batch 1)")
    de.add_argument("--seconds", type=_number(float, 0, 600, lo_open=True), default=2.0)
    de.add_argument("--threads", type=_number(int, 1, 256), default=2)
    de.add_argument("--json", action="store_true")
    de.set_defaults(func=cmd_perception_describe)
    for name, func, what in (
        ("features", cmd_perception_features, "encoder and decoder tokens of an image pair"),
        ("predict", cmd_perception_predict, "(t, R, v) of an image pair"),
    ):
        q = pe.add_parser(name, help=what)
        q.add_argument("--checkpoint", required=True)
        q.add_argument("--obs", required=True, help="the observation image (PNG or JPEG)")
        q.add_argument("--goal", required=True, help="the goal image")
        if name == "features":
            q.add_argument("--out", required=True, help=".npz file with enc_obs, enc_goal and dec")
        q.set_defaults(func=func)


def _add_train(sub) -> None:
    from .pairs import GOAL_CAMERAS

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
        p.add_argument("--device", default="cpu")
        p.add_argument("--threads", type=_number(int, 0, 256), default=0)
        p.add_argument("--out", default=None, help="run directory (default runs/train-<task>-<time>)")
        p.add_argument("--resume", action="store_true")
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=cmd_train)
    _add_train_mapper(tr)
    _add_train_pose(tr)
    ex = tr.add_parser("export", help="a finished run's model as a checkpoint to ship, with its card data")
    ex.add_argument("run", help="the run directory (the runs its --init came from are recorded too)")
    ex.add_argument("--out", required=True, help="FILE.safetensors (FILE.json is written beside it)")
    ex.add_argument("--half", action="store_true", help="store float16 weights (half the size)")
    ex.set_defaults(func=cmd_train_export)


def _add_train_mapper(tr) -> None:
    from .mapper_training import MapperDataConfig, MapperTrainConfig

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
    p.add_argument("--device", default=t.device)
    p.add_argument("--threads", type=_number(int, 0, 256), default=t.threads)
    p.add_argument("--out", default=None, help="run directory (default runs/train-mapper-<time>)")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train_mapper)


def _add_train_pose(tr) -> None:
    from .pose_training import PoseDataConfig, PoseTrainConfig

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
    p.add_argument("--device", default=t.device)
    p.add_argument("--threads", type=_number(int, 0, 256), default=t.threads)
    p.add_argument("--out", default=None, help="run directory (default runs/train-pose-<time>)")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train_pose)


def cmd_train_pose(args) -> int:
    from dataclasses import fields

    from .pose_training import PoseDataConfig, PoseTrainConfig, train

    cfg = PoseTrainConfig(**{f.name: getattr(args, f.name) for f in fields(PoseTrainConfig)})
    data = PoseDataConfig(**{f.name: getattr(args, f.name) for f in fields(PoseDataConfig) if f.name != "prefetch"})
    out = Path(args.out) if args.out else Path("runs") / time.strftime("train-pose-%Y%m%d-%H%M%S")
    return _run_trainer(train, cfg, data, out, args)


def cmd_train_mapper(args) -> int:
    from dataclasses import fields

    from .mapper_training import MapperDataConfig, MapperTrainConfig, default_out, train

    cfg = MapperTrainConfig(**{f.name: getattr(args, f.name) for f in fields(MapperTrainConfig)})
    data = MapperDataConfig(
        **{f.name: getattr(args, f.name) for f in fields(MapperDataConfig) if f.name not in ("camera", "prefetch")}
    )
    out = Path(args.out) if args.out else default_out()
    return _run_trainer(train, cfg, data, out, args)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="ans-debit", description="Modular image-goal navigation (ANS + DEBiT) on an embedded simulator.")
    sub = p.add_subparsers(dest="command", required=True)
    _add_run_commands(sub)
    _add_sim_and_bench(sub)
    _add_episodes(sub)
    _add_perception(sub)
    _add_train(sub)
    return p


def _on_sigterm(signum, frame):
    if begin_stop() and not defer(Terminated(signum)):  # a second signal while stopping is ignored
        raise Terminated(signum)


def _on_sigint(signum, frame):
    if begin_stop() and not defer(KeyboardInterrupt()):
        raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    # Ctrl-C is KeyboardInterrupt even where the shell started us with SIGINT ignored (a background job of
    # a script): the summary of the finished episodes is written either way
    previous_int = signal.signal(signal.SIGINT, _on_sigint)
    reset_stop()
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(argv) if argv is not None else None
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"ans-debit: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ans-debit: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("ans-debit: terminated", file=sys.stderr)
        return 143
    except OSError as e:  # a disk or permission problem the command did not anticipate
        where = f" '{e.filename}'" if e.filename else ""
        print(f"ans-debit: error: {e.strerror or e}{where}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


if __name__ == "__main__":
    sys.exit(main())
