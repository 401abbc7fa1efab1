"""``run``, ``sweep`` and ``config``: the run config from shortcuts, ``--set`` and ``--config``, and the runs."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from ..base.errors import Terminated, UserError
from .common import SEED, _add_recording_args, _choice, _config_number, _number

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
    "--scale": (
        "episodes.scale",
        lambda: _config_number("episodes.scale"),
        "scale of mesh scenes named by episodes (their units times this are metres)",
    ),
    "--episode-ids": (
        "episodes.ids",
        lambda: str,
        "run only these episodes (comma-separated ids) of the selection, each with the seed it has in the full "
        "run: a chosen episode re-runs as there (add --rrd to watch it)",
    ),
}


def _add_run_args(r, threshold: bool = True) -> None:
    from ..agent.components import REGISTRY, choices_help
    from ..base.configtools import get_value
    from ..runs.config import RunConfig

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
    r.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDRESS|local",
        help="run the episodes as Ray tasks on this cluster (local: a Ray instance of --workers CPUs here); the "
        "lines are written here, the same as with --workers (needs pip install 'ans-debit[ray]')",
    )
    r.add_argument("--resume", action="store_true", help="continue an existing run directory")
    r.add_argument("--json", action="store_true", help="print the summary as strict JSON on stdout")


def _base_config(path: str | None):
    from ..base.configtools import ConfigError, from_dict
    from ..runs.config import RunConfig, with_added_keys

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
    from ..base.configtools import ConfigError, apply_override, with_value
    from ..runs.config import RESOLVED_KEYS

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
    if (args.rrd or args.spawn) and getattr(args, "batch_episodes", 1) > 1:
        raise UserError(
            "a rerun recording (--rrd/--spawn) follows one episode at a time; use --batch-episodes 1 with it"
        )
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
    from ..base.rundir import dumps
    from ..runs.runner import run_episodes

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
            cfg,
            out,
            workers=args.workers,
            resume=args.resume,
            recorder_factory=factory,
            show_progress=not args.json,
            ray_address=args.ray_address,
            batch_episodes=args.batch_episodes,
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
    from ..base.rundir import dumps
    from ..runs.sweep import parse_thresholds, parse_vary, run_sweep, variant_name

    ts = parse_thresholds(args.thresholds)
    cfg = _run_config(args)
    vary = None
    if args.vary:
        if len(args.vary) > 1:
            raise UserError("one --vary per sweep (a grid of two settings: one sweep per value of the second)")
        vary = parse_vary(args.vary[0], cfg)
    out = Path(args.out) if args.out else Path("runs") / time.strftime("sweep-%Y%m%d-%H%M%S")
    rrd = _recording_target(args)
    factory = None
    if rrd is not None or args.spawn:

        def factory(t, name):
            from viz.recorder import RerunRecorder

            label = f"T={t:g}" if "/" not in name else f"{name.rpartition('/')[0]} T={t:g}"  # --vary: its value too
            return RerunRecorder(rrd / name if rrd is not None else None, spawn=args.spawn, name=label)

    try:
        rows = run_sweep(
            cfg,
            ts,
            out,
            workers=args.workers,
            resume=args.resume,
            show_progress=not args.json,
            recorder_factory=factory,
            independent=args.independent,
            ray_address=args.ray_address,
            vary=vary,
        )
    except (KeyboardInterrupt, Terminated) as e:
        code = 143 if isinstance(e, Terminated) else 130
        print(f"ans-debit: interrupted; finished episodes are in {out} (continue with --resume)", file=sys.stderr)
        return code
    if rrd is not None:
        _sweep_recording_index(rrd, ts, None if vary is None else [variant_name(vary[0], v) for v in vary[1]])
    if args.json:
        print(dumps(rows))
    else:
        print((out / "sweep.md").read_text())
    return 0


def _sweep_recording_index(rrd: Path, thresholds: list[float], variants: list[str] | None = None) -> None:
    """``FOLDER/README.md`` of a sweep's recording: a folder per threshold (per value of a setting swept
    beside T, and threshold), and how to compare them."""
    from ..base.rundir import atomic_write_text
    from ..runs.sweep import threshold_name

    prefixes = [""] if variants is None else [f"{v}/" for v in variants]
    first = f"{prefixes[0]}{threshold_name(thresholds[0])}"
    lines = [
        "# Threshold sweep recording: a folder per threshold, a rerun recording per episode",
        "",
        f"Compare one episode across thresholds in one viewer: `rerun {rrd}/{prefixes[0]}T_*/episode-000.rrd`",
        "(the recordings list on the left names each by its threshold). All of one threshold:",
        f"`rerun {rrd}/{first}/*.rrd`.",
        "",
        "| T | folder |",
        "|---|---|",
        *[f"| {t:g} | {p}{threshold_name(t)}/ |" for p in prefixes for t in thresholds],
    ]
    atomic_write_text(rrd / "README.md", "\n".join(lines) + "\n")


def cmd_config(args) -> int:
    from ..base.configtools import ConfigError, get_value, leaves, to_dict
    from ..runs.config import RANGES, RESOLVED_KEYS, RunConfig, check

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


def _add_run_commands(sub) -> None:
    r = sub.add_parser("run", help="run the navigator over an episode set and write a run directory")
    _add_run_args(r)
    r.add_argument(
        "--batch-episodes",
        type=_number(int, 1, 256),
        default=1,
        metavar="K",
        help="step K episodes in lockstep in each process, their observations through the detector and the "
        "mapper as one batch (results do not depend on it)",
    )
    _add_recording_args(r)
    r.set_defaults(func=cmd_run)

    sw = sub.add_parser("sweep", help="threshold sensitivity: one run per T, sweep.csv/md/png")
    sw.add_argument("--thresholds", required=True, help="lo:hi:step (e.g. 0.1:0.9:0.1) or a list (0.2,0.5,0.8)")
    sw.add_argument(
        "--independent",
        action="store_true",
        help="run each threshold on its own instead of forking episodes where T decides (same results, slower)",
    )
    sw.add_argument(
        "--vary",
        action="append",
        metavar="KEY=V1,V2,...",
        help="a config key swept beside T (e.g. agent.switch.stop_distance_m=0.25,0.35,0.5): a folder per value "
        "with its thresholds' runs; episodes fork where the key is first read (docs/sweeps.md)",
    )
    _add_run_args(sw, threshold=False)
    _add_recording_args(sw)
    sw.set_defaults(func=cmd_sweep)

    c = sub.add_parser("config", help="print the complete run config (defaults plus overrides) as JSON")
    _add_run_args(c)
    c.add_argument("--list", action="store_true", help="one line per key: value, type and range")
    c.set_defaults(func=cmd_config)
