"""The ``ans-debit`` command line.

User mistakes print one line (``ans-debit: error: ...``) on stderr and exit 2, parser errors included; a
worker process that died or hung (``errors.WorkerError``) prints one line too and exits 1.
Ctrl-C exits 130 and SIGTERM 143, after writing the summary of what is finished. Every numeric option is
range-checked where it is parsed; run options come from the config dataclasses (``ans_debit.runs.config``):
the shortcut flags (``run.SHORTCUTS``) and ``--set dotted.key=value`` are overrides of ``RunConfig()`` (or of a
``--config FILE``), with the defaults, types and ranges declared there.

The commands live in one module per group (``run``, ``bench``, ``episodes``, ``evaluation``, ``perception``,
``train``), each with its parser builder and handlers; ``common`` holds the shared argument helpers.
"""

from __future__ import annotations

import argparse
import signal
import sys

from ..base.errors import Terminated, UserError, WorkerError, begin_stop, defer, reset_stop
from .bench import ISA_CAPS, _add_sim_and_bench
from .common import Parser, UsageError
from .episodes import _add_episodes
from .evaluation import _add_pairs_and_eval
from .perception import _add_perception
from .run import SHORTCUTS, _add_run_commands, _base_config, _run_config
from .train import _add_train, command_from_config, train_configs

__all__ = [
    "ISA_CAPS",
    "SHORTCUTS",
    "Parser",
    "UsageError",
    "_base_config",
    "_run_config",
    "build_parser",
    "command_from_config",
    "main",
    "train_configs",
]


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="ans-debit", description="Modular image-goal navigation (ANS + DEBiT) on an embedded simulator.")
    sub = p.add_subparsers(dest="command", required=True)
    _add_run_commands(sub)
    _add_sim_and_bench(sub)
    _add_episodes(sub)
    _add_pairs_and_eval(sub)
    _add_perception(sub)
    _add_train(sub)
    return p


def _on_signal(signum, frame):
    exc = Terminated(signum) if signum == signal.SIGTERM else KeyboardInterrupt()
    if begin_stop() and not defer(exc):  # a second signal while stopping is ignored
        raise exc


def main(argv: list[str] | None = None) -> int:
    previous = signal.signal(signal.SIGTERM, _on_signal)
    # Ctrl-C is KeyboardInterrupt even where the shell started us with SIGINT ignored (a background job of
    # a script): the summary of the finished episodes is written either way
    previous_int = signal.signal(signal.SIGINT, _on_signal)
    # ... and where it started us with them blocked (a mask is inherited through fork and exec: a parent that
    # forked from a thread that blocks them, as multiprocessing's resource tracker does while it starts)
    blocked = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    reset_stop()
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(argv) if argv is not None else None
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"ans-debit: error: {e}", file=sys.stderr)
        return 2
    except WorkerError as e:  # a worker process died or hung; what was finished is kept
        print(f"ans-debit: error: {e}", file=sys.stderr)
        return 1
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
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
