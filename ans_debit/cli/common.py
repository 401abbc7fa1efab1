"""Shared pieces of the command line: the parser class, the one-line usage errors, the range-checked
number and choice types, and the scene, recording and output-folder arguments."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..base.errors import UserError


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
    """An argparse type with the type and range that ``ans_debit.runs.config`` declares for ``key``."""
    from ..base.configtools import _split_optional, leaves
    from ..runs.config import RANGES, RunConfig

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
    from ..sim.meshio import SceneLoadError
    from ..sim.scenes import load_scene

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


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def _command_line(args) -> str:
    import shlex

    argv = getattr(args, "argv", None)
    return " ".join(["ans-debit", *(shlex.quote(str(a)) for a in (sys.argv[1:] if argv is None else argv))])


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
